"""Ed25519 keys and DSSE envelopes (securesystemslib).

``keygen`` writes a PEM private key (mode 0600) and ``KEY.pub``, a JSON public key in
securesystemslib's format with its keyid.  ``sign`` wraps a payload in a DSSE envelope;
``open_envelope`` verifies the signature *first* and only then returns the payload,
raising :class:`~nsverify.errors.PlanError` with the failed check otherwise.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

from nsverify.artifacts.canonical import canonical_json
from nsverify.artifacts.files import write_atomic
from nsverify.errors import InputError, PlanError

__all__ = ["keygen", "load_public_key", "load_signer", "open_envelope", "sign"]


def keygen(path: str | Path) -> tuple[Path, Path]:
    """Create an Ed25519 key pair: private key at ``path`` (0600), public at ``path.pub``."""
    from securesystemslib.signer import CryptoSigner  # type: ignore[attr-defined]

    signer = CryptoSigner.generate_ed25519()
    private, public = Path(path), Path(f"{path}.pub")
    write_atomic(private, signer.private_bytes, mode=0o600)
    key = signer.public_key
    write_atomic(public, canonical_json({"keyid": key.keyid, **key.to_dict()}))
    return private, public


def load_signer(path: str | Path) -> Any:
    """The signer for a PEM private key written by :func:`keygen`."""
    from cryptography.hazmat.primitives.serialization import load_pem_private_key
    from securesystemslib.signer import CryptoSigner  # type: ignore[attr-defined]

    try:
        key = load_pem_private_key(Path(path).read_bytes(), None)
        return CryptoSigner(key)
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"cannot load the private key {path}: {exc}",
                         hint="create one with: nsverify keygen -o KEY") from None


def load_public_key(path: str | Path) -> Any:
    """A securesystemslib public key from a ``.pub`` file written by :func:`keygen`."""
    from securesystemslib.signer import SSlibKey  # type: ignore[attr-defined]

    try:
        data = json.loads(Path(path).read_text("utf-8"))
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
    except VerificationError as exc:
        raise PlanError(f"signature check failed: {exc}") from None
    except Exception as exc:
        raise PlanError(f"signature check failed: {type(exc).__name__}: {exc}") from None
    if env.payload_type != payload_type:
        raise PlanError(f"payload type check failed: {env.payload_type!r} is not "
                        f"{payload_type!r}")
    payload: bytes = env.payload
    return payload
