"""The swarm's own certificate authority: a CA, the broker's server certificate, client certificates.

Made with the ``cryptography`` package (ECDSA P-256, SHA-256) rather than the ``openssl`` CLI:
no subprocess, no dependency on an ``openssl`` binary being installed (a companion computer
may not have it), and the same package signs the bus commands (Ed25519,
:mod:`swarmctl.bus.auth`). mosquitto 2.0 with OpenSSL accepts these EC certificates.
"""

from __future__ import annotations

import dataclasses
import datetime
import ipaddress

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

__all__ = ["CertKey", "issue", "make_ca", "san_hosts"]

#: Validity of everything issued [days] (10 years: a lab renews by re-running ``secure init``).
VALID_DAYS = 3650


@dataclasses.dataclass(frozen=True)
class CertKey:
    """A certificate and its private key, PEM-encoded.

    Attributes
    ----------
    cert_pem : bytes
        X.509 certificate.
    key_pem : bytes
        PKCS#8 private key, unencrypted (files holding it are mode 0600).
    """

    cert_pem: bytes
    key_pem: bytes = dataclasses.field(repr=False)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _builder(subject: str, issuer: x509.Name, public_key) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.UTC)
    return (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
            .issuer_name(issuer)
            .public_key(public_key)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=VALID_DAYS)))


def make_ca(name: str) -> CertKey:
    """A self-signed CA certificate named ``name`` (path length 0: it signs only end entities)."""
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    cert = (_builder(name, subject, key.public_key())
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return CertKey(cert.public_bytes(serialization.Encoding.PEM), _key_pem(key))


def issue(ca: CertKey, common_name: str, *, server_hosts: tuple[str, ...] = ()) -> CertKey:
    """An end-entity certificate signed by ``ca``.

    Parameters
    ----------
    ca : CertKey
        The issuing CA.
    common_name : str
        Subject CN: the MQTT user name for clients, the host for the broker.
    server_hosts : tuple of str
        Non-empty: a server certificate (serverAuth) valid for these DNS names / IP addresses;
        empty: a client certificate (clientAuth).
    """
    ca_cert = x509.load_pem_x509_certificate(ca.cert_pem)
    ca_key = serialization.load_pem_private_key(ca.key_pem, password=None)
    key = ec.generate_private_key(ec.SECP256R1())
    b = (_builder(common_name, ca_cert.subject, key.public_key())
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
         .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH if server_hosts
                                               else ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False))
    if server_hosts:
        names: list[x509.GeneralName] = []
        for h in server_hosts:
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(h)))
            except ValueError:
                names.append(x509.DNSName(h))
        b = b.add_extension(x509.SubjectAlternativeName(names), critical=False)
    cert = b.sign(ca_key, hashes.SHA256())
    return CertKey(cert.public_bytes(serialization.Encoding.PEM), _key_pem(key))


def san_hosts(cert_pem: bytes) -> set[str]:
    """DNS names and IP addresses (as strings) a server certificate is valid for."""
    cert = x509.load_pem_x509_certificate(cert_pem)
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return set()
    return {str(v) for v in san.get_values_for_type(x509.IPAddress)} | set(san.get_values_for_type(x509.DNSName))
