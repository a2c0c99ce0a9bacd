"""One self-contained HTML page per run folder: ``report.html``.

Everything is inside the file — the figures as base64 PNG data URIs, the styles inline — so it
can be mailed, attached to a lab notebook or opened years later without the folder. It shows
the run's record (start, duration, exit status, command, host, versions, git commit, the
vehicles' PX4 versions, the config and the files it named with their SHA-256), the summary
(``summary.md``, rendered), every figure of the run folder, each drone's mode changes with their
reasons, the resolved config and the PX4 flight logs the folder holds.
"""

from __future__ import annotations

import base64
import html
import re
import time
from pathlib import Path

from swarmctl.flight_log import read_events

#: The report's file name in a run folder.
REPORT = "report.html"

_CSS = """
body{font:14px/1.45 system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;border-bottom:1px solid #ddd;margin-top:2em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 8px;text-align:left}
th{background:#f3f3f3}figure{margin:1.5em 0}img{max-width:100%}figcaption{color:#555}
pre{background:#f7f7f7;padding:.8em;overflow:auto;font-size:12px}code{background:#f3f3f3}
.bad{color:#a00;font-weight:bold}.ok{color:#060;font-weight:bold}
"""


def write_report(run_dir: Path, record: dict, figures: list[tuple[str, str]]) -> Path:
    """Write ``run_dir/report.html``.

    Parameters
    ----------
    run_dir : Path
        The run folder (``summary.md``, ``config.yaml``, event logs are read from it).
    record : dict
        Its ``run.json`` (:mod:`swarmctl.run_record`; {} for a folder without one).
    figures : list of (str, str)
        ``(png file name, caption)`` of every figure to embed, in order; missing files are listed
        as missing, never linked.

    Returns
    -------
    Path
        The report.
    """
    run_dir = Path(run_dir)
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{_e(run_dir.name)}</title>"
             f"<style>{_CSS}</style></head><body>", f"<h1>Run {_e(run_dir.name)}</h1>",
             _record_html(record)]
    summary = run_dir / "summary.md"
    if summary.exists():
        parts.append(markdown_html(summary.read_text(), heading_offset=1))
    parts.append("<h2>Figures</h2><p>Vector copies (SVG, PDF) of every figure are in the run folder.</p>")
    for name, caption in figures:
        png = run_dir / name
        if png.exists():
            data = base64.b64encode(png.read_bytes()).decode()
            parts.append(f"<figure><img alt='{_e(caption)}' src='data:image/png;base64,{data}'>"
                         f"<figcaption>{_e(name)}: {_e(caption)}</figcaption></figure>")
        else:
            parts.append(f"<p class='bad'>{_e(name)} missing</p>")
    parts.append(_events_html(run_dir))
    logs = record.get("px4_logs") or sorted(str(p.relative_to(run_dir)) for p in run_dir.rglob("*.ulg"))
    parts.append("<h2>PX4 flight logs</h2>" + (
        "<ul>" + "".join(f"<li><code>{_e(p)}</code></li>" for p in logs) + "</ul>" if logs
        else "<p>none in this folder (the mock PX4 writes none; set <code>ulog.download</code> for real "
             "vehicles)</p>"))
    config = run_dir / "config.yaml"
    if config.exists():
        parts.append(f"<h2>Resolved config</h2><details><summary>config.yaml</summary><pre>{_e(config.read_text())}"
                     "</pre></details>")
    parts.append(f"<p><small>Written by <code>swarmctl report</code> on "
                 f"{_e(time.strftime('%Y-%m-%d %H:%M:%S %Z'))}.</small></p></body></html>\n")
    out = run_dir / REPORT
    out.write_text("\n".join(parts))
    return out


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _record_html(record: dict) -> str:
    """The record as a table; every value is escaped here, once."""
    if not record:
        return "<p>This folder has no <code>run.json</code> (a run of an older swarmctl).</p>"
    rows = [("started", _e(record.get("started_utc", "-"))), ("ended", _e(record.get("ended_utc", "-")))]
    if "duration_s" in record:
        rows.append(("duration", f"{_e(record['duration_s'])} s"))
    code = record.get("exit_code")
    if code is not None:
        from swarmctl.outcome import ExitCode

        meaning = ExitCode(code).meaning if code in tuple(ExitCode) else "unknown"
        rows.append(("exit status", f"<span class='{'ok' if code == 0 else 'bad'}'>{_e(code)}</span>: {_e(meaning)}"))
    rows += [("command", f"<code>{_e(' '.join(record.get('command', [])))}</code>"),
             ("host", _e(record.get("host", "-"))), ("platform", _e(record.get("platform", "-")))]
    versions = record.get("versions", {})
    rows.append(("versions", _e(", ".join(f"{k} {v}" for k, v in versions.items() if v))))
    git = record.get("git")
    rows.append(("swarmctl source", _e(f"git {git['sha']}{' (with uncommitted changes)' if git.get('dirty') else ''}"
                                       if git else "installed package (no git checkout)")))
    for drone, v in (record.get("vehicles") or {}).items():
        text = v.get("error") or (f"PX4 {v.get('flight_sw')} {v.get('flight_sw_type', '')} "
                                  f"(git {v.get('flight_sw_git_hash', '')}), OS {v.get('os_sw', '')}")
        rows.append((f"vehicle {drone}", _e(text)))
    config = record.get("config", {})
    for key, f in [("config", config.get("source", {})), *(config.get("files") or {}).items()]:
        rows.append((key, f"<code>{_e(f.get('path'))}</code> sha256 {_e(f.get('sha256'))}"))
    body = "".join(f"<tr><th>{_e(k)}</th><td>{v}</td></tr>" for k, v in rows)
    return f"<h2>Record</h2><table>{body}</table>"


def _events_html(run_dir: Path) -> str:
    out = ["<h2>Mode changes</h2>"]
    files = sorted(run_dir.glob("*.events.jsonl"))
    t0 = None
    for f in files:
        for ev in read_events(f):
            t0 = ev["t_s"] if t0 is None else min(t0, ev["t_s"])
    for f in files:
        rows = [ev for ev in read_events(f) if ev.get("event") == "mode"]
        body = "".join(f"<tr><td>{ev['t_s'] - (t0 or 0):.2f}</td><td>{_e(ev.get('new'))}</td>"
                       f"<td>{_e(ev.get('reason', ''))}</td></tr>" for ev in rows)
        name = f.name.removesuffix(".events.jsonl")
        out.append(f"<details><summary>{_e(name)}: {len(rows)} mode changes, ends "
                   f"{_e(rows[-1].get('new') if rows else '-')}</summary><table><tr><th>t [s]</th><th>mode</th>"
                   f"<th>reason</th></tr>{body}</table></details>")
    return "".join(out)


def markdown_html(text: str, heading_offset: int = 0) -> str:
    """The small Markdown subset swarmctl writes (``#`` headings, ``|`` tables, ``-`` lists,
    paragraphs, `code`) as HTML, every text escaped."""
    out: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            level = min(6, len(line) - len(line.lstrip("#")) + heading_offset)
            out.append(f"<h{level}>{_inline(line.lstrip('#').strip())}</h{level}>")
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                cells = [c.strip() for c in lines[i].strip().strip("|").split("|")]
                if not all(re.fullmatch(r":?-+:?", c) for c in cells):
                    rows.append(cells)
                i += 1
            head, *body = rows or [[]]
            out.append("<table><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr>"
                       + "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body)
                       + "</table>")
            continue
        elif line.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{_inline(lines[i][2:])}</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
            continue
        elif line.strip():
            out.append(f"<p>{_inline(line)}</p>")
        i += 1
    return "\n".join(out)


def _inline(text: str) -> str:
    return re.sub(r"`([^`]*)`", lambda m: f"<code>{m.group(1)}</code>", _e(text))
