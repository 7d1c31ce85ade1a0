"""Ed25519 keys and DSSE envelopes (securesystemslib).

``keygen`` writes a PEM private key (mode 0600) and ``KEY.pub``, a JSON public key in
securesystemslib's format with its keyid; it never replaces an existing key unless told
to.  ``load_signer`` refuses a private key that group or others may access, as ssh does.
``sign`` wraps a payload in a DSSE envelope; ``open_envelope`` verifies the signature
*first* and only then returns the payload, raising :class:`~nsverify.errors.PlanError`
with the failed check otherwise.
"""

from __future__ import annotations

import copy
import os
import stat
from pathlib import Path
from typing import Any

from nsverify.artifacts.canonical import canonical_json
from nsverify.artifacts.files import PRIVATE, read_limited, write_atomic
from nsverify.artifacts.strict import loads_json
from nsverify.errors import InputError, PlanError

__all__ = ["KEY_LIMIT", "keygen", "load_public_key", "load_signer", "open_envelope", "sign"]

KEY_LIMIT = 1 << 16  # bytes: an Ed25519 key file has a few hundred


def keygen(path: str | Path, overwrite: bool = False) -> tuple[Path, Path]:
    """Create an Ed25519 key pair: private key at ``path`` (0600), public at ``path.pub``.

    An existing ``path`` or ``path.pub`` is an error unless ``overwrite``.
    """
    from securesystemslib.signer import CryptoSigner  # type: ignore[attr-defined]

    private, public = Path(path), Path(f"{path}.pub")
    existing = [str(p) for p in (private, public) if os.path.lexists(p)]
    if existing and not overwrite:
        raise InputError(f"refusing to replace the existing key file(s) {existing}",
                         hint="choose another path, or pass --force to replace the key pair.")
    signer = CryptoSigner.generate_ed25519()
    write_atomic(private, signer.private_bytes, mode=PRIVATE)
    key = signer.public_key
    write_atomic(public, canonical_json({"keyid": key.keyid, **key.to_dict()}))
    return private, public


def _private_bytes(path: Path) -> bytes:
    """The key file's bytes, if only its owner may access it (checked on the open file)."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)  # a FIFO must not block
    with os.fdopen(fd, "rb") as handle:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise InputError(f"cannot load the private key {path}: it is not a regular file")
        data = handle.read(KEY_LIMIT + 1)
    if _is_public_key(data):
        private = path.with_suffix("") if path.suffix == ".pub" else "KEY"
        raise InputError(f"{path} is a public key; --key takes the private key ({private}, "
                         "written beside it by nsverify keygen)",
                         hint="pass the file without .pub; the public key is for "
                              "verify-plan, bound and simulate (--public-key).")
    if mode & 0o077:
        raise InputError(f"refusing the private key {path}: its mode {oct(mode & 0o777)} "
                         "lets group or others access it, so it may have leaked",
                         hint=f"if it is still secret, restrict it with: chmod 600 {path}")
    if len(data) > KEY_LIMIT:
        raise InputError(f"cannot load the private key {path}: it has more than "
                         f"{KEY_LIMIT:,} bytes, so it is not a key written by nsverify keygen")
    return data


def _is_public_key(data: bytes) -> bool:
    """Whether ``data`` is a public key file as keygen writes it (a JSON object with
    ``keytype`` and ``keyval``), not a PEM private key."""
    head = data.lstrip()[:1]
    if head != b"{":
        return False
    try:
        doc = loads_json(data)
    except ValueError:
        return False
    return isinstance(doc, dict) and "keyval" in doc and "keytype" in doc


def load_signer(path: str | Path) -> Any:
    """The signer for a PEM private key written by :func:`keygen` (mode 0600 or stricter)."""
    from cryptography.hazmat.primitives.serialization import load_pem_private_key
    from securesystemslib.signer import CryptoSigner  # type: ignore[attr-defined]

    try:
        key = load_pem_private_key(_private_bytes(Path(path)), None)
        return CryptoSigner(key)
    except (OSError, ValueError, TypeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) else exc
        raise InputError(f"cannot load the private key {path}: {reason}",
                         hint="create one with: nsverify keygen -o KEY") from None


def load_public_key(path: str | Path) -> Any:
    """A securesystemslib public key from a ``.pub`` file written by :func:`keygen`."""
    from securesystemslib.signer import SSlibKey  # type: ignore[attr-defined]

    try:
        raw = read_limited(path, KEY_LIMIT)
        if raw.lstrip().startswith(b"-----BEGIN") and b"PRIVATE KEY" in raw[:100]:
            raise InputError(f"{path} is a private key, not a public one",
                             hint=f"pass the public key {path}.pub that nsverify keygen wrote "
                                  "beside it (and keep the private key private).")
        data = loads_json(raw)
        if not isinstance(data, dict):
            raise TypeError(f"a public key is a JSON object, not a {type(data).__name__}")
        keyid = data.pop("keyid")
        return SSlibKey.from_dict(keyid, data)
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"cannot load the public key {path}: {exc}",
                         hint="pass the KEY.pub file written by nsverify keygen.") from None


def sign(payload: bytes, payload_type: str, signer: Any) -> dict[str, Any]:
    """A DSSE envelope (as a JSON-ready dict) over ``payload``."""
    from securesystemslib.dsse import Envelope

    envelope = Envelope(payload=payload, payload_type=payload_type, signatures={})
    envelope.sign(signer)
    result: dict[str, Any] = envelope.to_dict()
    return result


def _signature_problem(envelope: Any, public_key: Any) -> str:
    """Why no signature verified, in this project's words, naming the key ids."""
    signers = sorted({str(sig.keyid) for sig in envelope.signatures.values()})
    given = str(public_key.keyid)
    if given not in signers:
        names = ", ".join(signers) or "no key"
        return (f"the plan is signed by key {names}, but the public key given has key id "
                f"{given}")
    return (f"the signature by key {given} does not match the payload: the plan was changed "
            "after it was signed, or the signature is corrupt")


def open_envelope(envelope: Any, public_key: Any, payload_type: str) -> bytes:
    """Verify the signature, then the payload type; return the payload bytes."""
    from securesystemslib.dsse import Envelope
    from securesystemslib.exceptions import VerificationError

    try:
        env = Envelope.from_dict(copy.deepcopy(envelope))  # from_dict consumes its input
    except Exception as exc:
        raise PlanError(f"signature check failed: the envelope is malformed ({exc})") from None
    try:
        env.verify([public_key], 1)
    except VerificationError:
        raise PlanError(f"signature check failed: {_signature_problem(env, public_key)}",
                        hint="verify with the KEY.pub of the key that signed the plan, or "
                             "re-plan with your key.") from None
    except Exception as exc:
        raise PlanError(f"signature check failed: {type(exc).__name__}: {exc}") from None
    if env.payload_type != payload_type:
        raise PlanError(f"payload type check failed: {env.payload_type!r} is not "
                        f"{payload_type!r}")
    payload: bytes = env.payload
    return payload
