"""MAVLink 2 signing with pymavlink's own implementation (``mavfile.setup_signing``).

The key comes from ``[mavlink] signing_key_file``: a file of exactly 32 bytes is the raw secret
key; anything else is a passphrase (its text, surrounding whitespace stripped, one word, ASCII)
turned into the key as MAVProxy's ``signing setup``/``signing key`` do: SHA-256 of the ASCII
passphrase. The same passphrase given to MAVProxy or Mission Planner (which hashes it the same
way) and to the autopilot therefore gives the same key.

With a key every message we send is signed and every message received must carry a valid
signature with a fresh timestamp. Unsigned messages are rejected, except ``RADIO_STATUS`` and
``RADIO`` (:func:`allow_unsigned`, MAVProxy's policy: a SiK telemetry radio injects those
itself and cannot sign); the daemon reads neither.

:func:`guard_stream_timestamps` closes a hole in pymavlink 2.4's ``check_signature``: it records
the timestamp of a (link id, system, component) stream *before* it compares the signature, so
one forged frame with a wrong key and a huge timestamp that names the vehicle's stream makes
pymavlink reject every genuine frame of that stream afterwards ("old timestamp"). The guard
restores the previous timestamp when the signature does not match.

It also tells the two failures apart (``parser.signing_failure``): ``"key"`` (the signature is
wrong) or ``"clock"`` (a correct signature on the first frame of a stream whose timestamp is more
than a minute behind ours: pymavlink's rule for new streams). The second is an autopilot that
holds the key but whose signing clock lags (ArduPilot without GPS resumes from its last saved
timestamp); it catches up from the first signed frame it receives from us, so on ``udpin`` the
link makes it a peer even though its frames are still dropped (``oldstamp``) -- otherwise neither
side would ever hear the other.
"""

from __future__ import annotations

import hashlib
import logging
import stat
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mav

import dino_explorer.companion.mavlink  # noqa: F401  (MAVLINK20 before pymavlink)
from dino_explorer.companion.errors import UserError

log = logging.getLogger(__name__)

KEY_LEN = 32
ALLOW_UNSIGNED_IDS = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS, 166})  # 166: RADIO (ardupilotmega)
_MISSING = object()


def passphrase_to_key(passphrase: str) -> bytes:
    """MAVProxy's ``passphrase_to_key``: SHA-256 of the ASCII passphrase."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def load_key(path: str | Path) -> bytes:
    """The 32-byte secret key from ``path`` (see the module doc); one-line UserError if unusable."""
    where = f"[mavlink].signing_key_file {path}"
    p = Path(path).expanduser()
    try:
        data = p.read_bytes()
        mode = p.stat().st_mode
    except FileNotFoundError:
        raise UserError(f"{where}: no such file") from None
    except OSError as exc:
        raise UserError(f"{where}: cannot be read ({exc.strerror or exc})") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("%s is readable by other users (mode %o); chmod 600 it", where, mode & 0o777)
    if len(data) == KEY_LEN:
        return data
    try:
        text = data.decode("ascii").strip()
    except UnicodeDecodeError:
        raise UserError(f"{where}: neither a 32-byte key nor an ASCII passphrase") from None
    if not text:
        raise UserError(f"{where}: is empty")
    if len(text.split()) != 1:
        raise UserError(f"{where}: the passphrase must be one word (as MAVProxy's `signing setup` takes it)")
    return passphrase_to_key(text)


def allow_unsigned(_mav: Any, msg_id: int) -> bool:
    """pymavlink's ``allow_unsigned_callback``: which unsigned (or badly signed) messages pass."""
    return msg_id in ALLOW_UNSIGNED_IDS


def guard_stream_timestamps(parser: Any) -> None:
    """Wrap ``parser.check_signature`` (a pymavlink ``MAVLink``) so a frame whose signature fails
    leaves the stream's last timestamp as it was (see the module doc)."""
    original = parser.check_signature
    stamps = parser.signing.stream_timestamps
    parser.signing_failure = ""

    def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        key = (msgbuf[-13], src_system, src_component)
        before = stamps.get(key, _MISSING)
        ok = original(msgbuf, src_system, src_component)
        if not ok:
            if before is _MISSING:
                stamps.pop(key, None)
            else:
                stamps[key] = before
            keyed = signature_matches(parser.signing.secret_key, msgbuf)
            parser.signing_failure = "clock" if keyed and before is _MISSING else "key"
        return ok

    parser.check_signature = check_signature


def signature_matches(secret_key: bytes, msgbuf: bytes | bytearray) -> bool:
    """The 6-byte signature of a signed MAVLink 2 frame, as the spec (and pymavlink) define it:
    the first 48 bits of SHA-256(key + frame up to the signature)."""
    return hashlib.sha256(bytes(secret_key) + bytes(msgbuf[:-6])).digest()[:6] == bytes(msgbuf[-6:])


def enable(conn: Any, key: bytes) -> None:
    """Sign outgoing, verify incoming on a pymavlink connection (``mavfile``)."""
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)
    guard_stream_timestamps(conn.mav)
    # pymavlink's check_signature logs "new stream", "sig mismatch", "old timestamp" at INFO for
    # each frame it rejects (two lines per hostile frame): the link counts those frames instead
    logging.getLogger("pymavlink").setLevel(logging.WARNING)
