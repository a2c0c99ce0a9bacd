"""The identification pipeline of ``swarmctl identify``, as one pure function.

Paper Sec. "System Identification", step by step (``docs/identification.md``, Sec. "Pipeline"):

1. offsets: the means of ``u`` and ``v_z`` are removed (the model is of deviations; the hover
   force the controller found is not part of it);
2. order: PBSID_opt singular values (eq. I6) without delay shift, :func:`select_order` unless an
   order is imposed;
3. delay: whole-sample scan by one-step prediction error (eq. I15) at that order, unless imposed;
   the order is then re-read from the singular values of the shifted data (an unremoved delay
   costs states), and the scan repeated at the new order until the pair (order, delay) repeats.
   For a record whose input may be stamped late (a PX4 ULog, ``IdentData.input_late_max_s``)
   the scan also tries advancing the input; an advance is an offset of the log's stamps, reported
   as ``input_advance_s``, and the model gets no delay from it.  A whole-sample advance leaves the
   input leading its effect by a part of a sample that drifts over the record (the logger's phase
   against the sender's); its average over one logging interval ``T``,
   ``(1 - e^{-sT})/(sT) ~ 1/(1 + sT/2)``, is one more state, so with an advance the automatic
   order is at least one more than the record suggests without it;
4. PBSID_opt on the shifted data (``u_{k-d}`` against ``y_k``);
5. validation: VAF of the simulated output (eq. I14) on the validation record (another flight,
   or the held-out end of the same one);
6. continuous time: ZOH inverse (eq. I11), Tustin when a pole has no ZOH equivalent; optional
   balanced residualization (eq. I12); transfer function ``num/den`` + ``delay_s = d dt``;
7. non-parametric ``G(j w)`` from the same record, the excitation as instrument (eq. I13).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from swarmctl.ident.conversion import ContinuousModel, d2c, transfer_function
from swarmctl.ident.dataset import IdentData, split
from swarmctl.ident.delay import DelayEstimate, estimate_delay, scan_candidates, shift
from swarmctl.ident.frequency import FrequencyResponseEstimate, frequency_response_estimate
from swarmctl.ident.pbsid import PBSIDResult, pbsid_opt
from swarmctl.ident.reduction import balanced_residualization
from swarmctl.ident.validation import Validation, validate

__all__ = ["IdentificationResult", "identify"]


@dataclass(frozen=True)
class IdentificationResult:
    """Everything ``swarmctl identify`` reports and writes.

    Attributes
    ----------
    estimation, validation : IdentData
        Records used to fit and to validate.
    validation_is_separate : bool
        True when ``validation`` is another record, False for a held-out part of the estimation log.
    u_offset_n, vz_offset_mps : float
        Means removed from the estimation record [N], [m/s].
    delay : DelayEstimate or None
        Delay scan (None when the delay was imposed).
    delay_samples : int
        Input shift used [samples]; negative: the input advanced by ``-delay_samples``.
    order_source : str
        How the order was chosen: ``singular values``, ``imposed``, or ``singular values + 1
        (input advanced)`` (step 3).
    fit : PBSIDResult
        Final PBSID_opt model (discrete, on the shifted data); its singular values and
        ``suggested_order`` are the order choice shown to the user.
    estimation_fit, validation_fit : Validation
        Simulation of the model on each record (shifted), with its VAF.
    continuous : ContinuousModel
        Continuous model with ``delay_s`` (after the optional reduction).
    num, den : list of float
        Its transfer function ``F_z`` [N] -> ``v_z`` [m/s], highest power first, ``den`` monic.
    frf : FrequencyResponseEstimate
        Non-parametric estimate from the estimation record.
    """

    estimation: IdentData
    validation: IdentData
    validation_is_separate: bool
    u_offset_n: float
    vz_offset_mps: float
    delay: DelayEstimate | None
    delay_samples: int
    order_source: str
    fit: PBSIDResult
    estimation_fit: Validation
    validation_fit: Validation
    continuous: ContinuousModel
    num: list[float]
    den: list[float]
    frf: FrequencyResponseEstimate

    @property
    def delay_s(self) -> float:
        """Input-output delay of the model [s] (0 when the input was advanced)."""
        return self.continuous.delay_s

    @property
    def input_advance_s(self) -> float:
        """How much earlier than its log stamps the input was taken [s] (0: not advanced)."""
        return max(0, -self.delay_samples) * self.estimation.dt_s


def _centered(data: IdentData) -> tuple[np.ndarray, np.ndarray]:
    return data.u_n - np.mean(data.u_n), data.vz_mps - np.mean(data.vz_mps)


def identify(estimation: IdentData, validation: IdentData | None = None, past: int = 30,
             future: int | None = None, order: int | None = None, max_order: int = 8,
             delay_s: float | None = None, max_delay_s: float = 0.2, max_advance_s: float | None = None,
             reduce_to: int | None = None, holdout: float = 0.3, segment_s: float = 20.0,
             progress: Callable[[str], None] | None = None) -> IdentificationResult:
    """Run the pipeline of the module docstring.

    Parameters
    ----------
    estimation : IdentData
        Excitation record (uniform grid).
    validation : IdentData, optional
        Separate validation record at the same sample period; default: the last ``holdout``
        fraction of ``estimation`` is held out (and not used to fit).
    past, future : int
        PBSID_opt windows ``p``, ``f`` [samples] (paper: 30, 30).
    order : int, optional
        Impose the model order (default: from the singular values).
    max_order : int
        Largest automatic order.
    delay_s : float, optional
        Impose the input delay [s] (rounded to whole samples; negative: an input advance);
        default: scanned.
    max_delay_s : float
        Largest delay scanned [s].
    max_advance_s : float, optional
        Largest input advance scanned [s]; default ``estimation.input_late_max_s`` (0 for a
        record stamped when each input was issued, one logging interval for a PX4 ULog).
    reduce_to : int, optional
        Reduce the continuous model to this many states (balanced residualization).
    holdout : float
        Held-out fraction when no validation record is given.
    segment_s : float
        Welch segment of the frequency-response estimate [s].
    progress : callable, optional
        Receives one line per step (long steps announce themselves).

    Returns
    -------
    IdentificationResult

    Raises
    ------
    ValueError
        A constant input or output, records too short for the windows, sample periods that
        differ, a model that cannot be converted or reduced.
    """
    say = progress or (lambda _msg: None)
    separate = validation is not None
    if validation is not None:
        if abs(validation.dt_s - estimation.dt_s) > 1e-9:
            raise ValueError(f"validation record sampled at {1 / validation.dt_s:g} Hz, estimation at "
                             f"{1 / estimation.dt_s:g} Hz: resample both at one rate")
    else:
        estimation, validation = split(estimation, holdout)
    dt = estimation.dt_s
    for rec in (estimation, validation):
        for name, x in (("input u_n", rec.u_n), ("output vz_mps", rec.vz_mps)):
            if not np.std(x) > 0:
                raise ValueError(f"{rec.source}: the {name} is constant: nothing to identify from")
    u, y = _centered(estimation)
    uv, yv = _centered(validation)

    suggestions: dict[int, int] = {}

    def suggested(d: int) -> int:
        if d not in suggestions:
            us, ys = shift(u, y, d)
            suggestions[d] = pbsid_opt(us, ys, dt, past=past, future=future, max_order=max_order).suggested_order
        return suggestions[d]

    def automatic(d: int) -> int:  # step 3: an advance leaves a sub-sample lead, one more state
        return max(suggested(d), min(max_order, suggested(0) + 1)) if d < 0 else suggested(d)

    say(f"order: PBSID_opt p={past} f={future or past} singular values, {estimation.n_samples} samples")
    advance_s = estimation.input_late_max_s if max_advance_s is None else float(max_advance_s)
    d = 0 if delay_s is None else round(delay_s / dt)
    n = automatic(d) if order is None else int(order)
    delay = None
    scanned: set[int] = set()
    while delay_s is None and n not in scanned:  # the order and the delay depend on each other
        scanned.add(n)
        first = int(scan_candidates(dt, max_delay_s, advance_s)[0])
        span = f"{first * dt:.3g}..{max_delay_s:g} s (negative: input advanced)" if first < 0 else \
            f"0..{max_delay_s:g} s"
        say(f"delay: scanning {span} with order-{n} models")
        delay = estimate_delay(u, y, dt, max_delay_s=max_delay_s, order=n, past=past, future=future,
                               max_advance_s=advance_s)
        d = delay.delay_samples
        if order is None:
            n = automatic(d)
    source = "imposed" if order is not None else (
        "singular values" if n == suggested(d) else "singular values + 1 (input advanced)")
    say(f"model: PBSID_opt order {n}, " + (f"input delay {d} samples ({d * dt:.3g} s)" if d >= 0 else
        f"input advanced {-d} samples ({-d * dt:.3g} s earlier than its log stamps), no delay"))
    us, ys = shift(u, y, d)
    fit = pbsid_opt(us, ys, dt, past=past, future=future, order=n, max_order=max_order)
    est_fit = validate(fit.model, us, ys[:, 0])
    uvs, yvs = shift(uv, yv, d)
    val_fit = validate(fit.model, uvs, yvs[:, 0])

    try:
        cont = d2c(fit.model, delay_s=max(d, 0) * dt, method="zoh")
    except ValueError as err:
        say(f"continuous time: {err}; using the bilinear (Tustin) inverse")
        cont = d2c(fit.model, delay_s=max(d, 0) * dt, method="tustin")
    if reduce_to is not None and reduce_to < cont.order:
        say(f"reduction: {cont.order} -> {reduce_to} states")
        cont = balanced_residualization(cont, reduce_to)
    num, den = transfer_function(cont)
    frf = frequency_response_estimate(estimation.u_n, estimation.vz_mps, dt, excitation=estimation.exc_n,
                                      segment_s=segment_s)
    return IdentificationResult(
        estimation=estimation, validation=validation, validation_is_separate=separate,
        u_offset_n=float(np.mean(estimation.u_n)), vz_offset_mps=float(np.mean(estimation.vz_mps)),
        delay=delay, delay_samples=d, order_source=source, fit=fit, estimation_fit=est_fit,
        validation_fit=val_fit, continuous=cont, num=num, den=den, frf=frf)
