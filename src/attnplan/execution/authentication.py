"""Authentication on TCP and serial links: the shared secret, the handshake's proofs and
session keys, and the tag (``mac``) that every later message carries.

The secret never travels: each side proves it knows it over a nonce the other just drew,
and the tags are keyed with a key of that session alone (see the handshake below), so a
recorded session cannot be replayed. The sessions that run the handshake are in
``sessions.py``.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
from collections.abc import Mapping
from typing import Any

from ..errors import InputError
from ..files import read_bytes

SECRET_ENV = "ATTNPLAN_SECRET"


def read_secret(path: str | None, environ: Mapping[str, str] | None = None) -> bytes:
    """The shared secret: from the file ``path`` if given, else from ``$ATTNPLAN_SECRET``.

    Raises :class:`InputError` when there is none (or it is empty): no connection is ever
    accepted or made without one.
    """
    environ = os.environ if environ is None else environ
    if path is not None:
        # pipes: a secret may come from process substitution (--secret-file <(pass show ...)).
        secret = read_bytes(path, "secret file", pipes=True).strip()
        if not secret:
            raise InputError(f"{path}: secret file is empty")
        return secret
    value = environ.get(SECRET_ENV, "").strip()
    if not value:
        raise InputError(f"no shared secret: give a secret file or set {SECRET_ENV}")
    return value.encode()


# The handshake (challenge-response) and message authentication. The secret never travels:
#   robot      -> hello     {robot, nonce: N_r}
#   controller -> challenge {robot, nonce: N_r, challenge: N_c, proof: HMAC(secret, "controller" | robot | N_r | N_c)}
#   robot      -> auth      {robot, challenge: N_c, state}, tagged with the session key
#   controller -> welcome   tagged with the session key (or refused)
# with the session key K = HMAC(secret, "session" | robot | N_c | N_r). Each side proves it
# knows the secret over a nonce the other just drew, so nothing recorded from an earlier
# session is accepted again; every later message in either direction carries "mac", an
# HMAC-SHA256 tag keyed with K, and the replay counters restart only with a new key.
MAC_FIELD = "mac"
NONCE_BYTES = 16


def new_nonce() -> str:
    """A fresh random nonce (hex)."""
    return os.urandom(NONCE_BYTES).hex()


def is_nonce(value: Any) -> bool:
    """Whether ``value`` looks like a nonce of ours (lowercase hex of the right length)."""
    return isinstance(value, str) and len(value) == 2 * NONCE_BYTES and all(c in "0123456789abcdef" for c in value)


def _hmac(secret: bytes, label: str, name: str, *nonces: str) -> bytes:
    covered = "\n".join((f"attnplan/2 {label}", json.dumps(name), *nonces)).encode()
    return hmac.new(secret, covered, hashlib.sha256).digest()


def controller_proof(secret: bytes, name: str, robot_nonce: str, controller_nonce: str) -> str:
    """The controller's proof (hex) that it knows ``secret``, over the robot's fresh nonce."""
    return _hmac(secret, "controller", name, robot_nonce, controller_nonce).hex()


def session_key(secret: bytes, name: str, controller_nonce: str, robot_nonce: str) -> bytes:
    """The key of one session's message tags, derived from both nonces."""
    return _hmac(secret, "session", name, controller_nonce, robot_nonce)


def message_tag(message: Mapping[str, Any], key: bytes) -> str:
    """The HMAC-SHA256 tag (hex) of ``message`` (its ``mac`` field aside), keyed with ``key``."""
    body = {k: v for k, v in message.items() if k != MAC_FIELD}
    covered = b"\n".join((
        b"attnplan-message/2",
        json.dumps(body.get("robot")).encode(),
        json.dumps(body.get("seq")).encode(),
        json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode(),
    ))
    return hmac.new(key, covered, hashlib.sha256).hexdigest()


def seal(message: dict[str, Any], key: bytes) -> dict[str, Any]:
    """``message`` with its tag."""
    return {**message, MAC_FIELD: message_tag(message, key)}


def tag_ok(message: Any, key: bytes) -> bool:
    """Whether ``message`` carries a correct tag (constant-time comparison)."""
    if not isinstance(message, dict) or not isinstance(message.get(MAC_FIELD), str):
        return False
    try:
        expected = message_tag(message, key)
    except (TypeError, ValueError):  # not JSON-serialisable back (NaN...)
        return False
    return hmac.compare_digest(message[MAC_FIELD].encode("ascii", "replace"), expected.encode())
