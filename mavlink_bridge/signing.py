"""MAVLink 2 message signing: the key file, and a verifier that says *why* it refuses.

A signed MAVLink 2 frame ends with a 13-byte block: ``link_id`` (1 byte), a 48-bit
``timestamp`` (10 µs units since 2015-01-01 00:00 GMT) and the first 6 bytes of
``SHA-256(secret_key + frame[:-6])``. The MAVLink signing spec asks the receiver to refuse a
frame whose signature is wrong, and one whose timestamp is not newer than the last accepted
one of the same *stream* ``(link_id, system, component)`` (a replay); a stream never seen
is accepted only if its timestamp is at most one minute behind the receiver's own clock.

Why a verifier of our own rather than pymavlink's (``MAVLink.signing``): pymavlink reports
every refusal as the same "Invalid signature", so unsigned, forged and replayed frames cannot
be counted apart; and it records a stream's timestamp *before* checking the signature, so
one forged frame with a timestamp far in the future makes every genuine frame of that stream
look like a replay until the clock catches up. :class:`SignatureVerifier` records a
timestamp only once the signature is right. Outgoing frames are signed by pymavlink's
packer (:func:`signing_state`), which is correct.

PX4 (``mavlink_sign_control.cpp``) accepts three messages unsigned even when signing is
required — RADIO_STATUS, ADSB_VEHICLE, COLLISION (traffic a radio or a transponder injects);
:data:`ACCEPTED_UNSIGNED` is the same set.
"""

from __future__ import annotations

import hashlib
import hmac
import stat
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "ACCEPTED_UNSIGNED",
    "KEY_BYTES",
    "SignatureVerifier",
    "SigningPolicy",
    "Verdict",
    "load_key",
    "mavlink_timestamp",
    "signing_state",
]

KEY_BYTES = 32
_EPOCH_2015_S = 1_420_070_400  # 2015-01-01 00:00:00 GMT, MAVLink signing's epoch
_TICKS_PER_S = 100_000  # the timestamp counts 10 µs
_NEW_STREAM_MAX_AGE = 60 * _TICKS_PER_S  # the spec's "one minute behind our clock"
_SIGNATURE_BLOCK = 13  # link_id (1) + timestamp (6) + signature (6)

#: Accepted without a signature even when signing is required (PX4's ``unsigned_messages``).
ACCEPTED_UNSIGNED = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
        mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
        mavlink.MAVLINK_MSG_ID_COLLISION,
    }
)

#: What :meth:`SignatureVerifier.check` concludes about one frame.
Verdict = Literal["authentic", "unsigned_accepted", "unsigned", "bad_signature", "replayed"]


def mavlink_timestamp(wall_s: float) -> int:
    """The signing timestamp of a wall-clock time (``time.time()``): 10 µs since 2015."""
    return max(0, int((wall_s - _EPOCH_2015_S) * _TICKS_PER_S))


def load_key(path: Path) -> bytes:
    """The 32-byte secret of a key file: 64 hexadecimal digits (surrounding whitespace is
    ignored), e.g. ``python -c "import secrets; print(secrets.token_hex(32))" > fc.key``.

    Like an SSH private key, the file must not be readable by group or others
    (``chmod 600``): a key that others can read authenticates nobody. ``ValueError`` names
    the file and what is wrong.
    """
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else err
        raise ValueError(f"signing key {path}: {reason}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ValueError(
            f"signing key {path}: readable by others (mode {stat.S_IMODE(mode):03o}); chmod 600 it"
        )
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise ValueError(
            f"signing key {path}: must be {2 * KEY_BYTES} hexadecimal digits ({KEY_BYTES} bytes)"
        )
    return key


@dataclass(frozen=True)
class SigningPolicy:
    """How a link signs and verifies: the secret, and whether unsigned input is refused.

    ``require`` False accepts unsigned frames (still refusing forged and replayed signed
    ones): the migration mode for a fleet of ground stations that are not all keyed yet.
    """

    key: bytes = field(repr=False)
    require: bool = True

    def __post_init__(self) -> None:
        if len(self.key) != KEY_BYTES:
            raise ValueError(f"key: must be {KEY_BYTES} bytes, got {len(self.key)}")


def signing_state(policy: SigningPolicy, link_id: int, wall_s: float) -> mavlink.MAVLinkSigning:
    """pymavlink signing state that signs outgoing frames (``MAVLink.signing``)."""
    state = mavlink.MAVLinkSigning()
    state.secret_key = policy.key
    state.sign_outgoing = True
    state.link_id = link_id
    state.timestamp = mavlink_timestamp(wall_s)
    return state


class SignatureVerifier:
    """Checks the signature block of received frames (module docstring); pure but for the
    per-stream timestamps it keeps and the wall clock it is given."""

    def __init__(self, policy: SigningPolicy, clock: Callable[[], float] = time.time) -> None:
        self.policy = policy
        self._clock = clock
        self._streams: dict[tuple[int, int, int], int] = {}
        self._latest = 0  # the newest timestamp accepted: our clock never runs behind it

    def check(self, msg: mavlink.MAVLink_message) -> Verdict:
        """The verdict on one decoded message (its frame bytes are ``msg.get_msgbuf()``)."""
        frame = bytes(msg.get_msgbuf())
        header = msg.get_header()
        if not header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED:
            if msg.get_msgId() in ACCEPTED_UNSIGNED or not self.policy.require:
                return "unsigned_accepted"
            return "unsigned"
        if len(frame) < _SIGNATURE_BLOCK + 12:
            return "bad_signature"
        block = frame[-_SIGNATURE_BLOCK:]
        link_id, timestamp = block[0], int.from_bytes(block[1:7], "little")
        expected = hashlib.sha256(self.policy.key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, block[7:]):
            return "bad_signature"
        stream = (link_id, header.srcSystem, header.srcComponent)
        last = self._streams.get(stream)
        now = max(mavlink_timestamp(self._clock()), self._latest)
        if last is not None and timestamp <= last:
            return "replayed"
        if last is None and timestamp + _NEW_STREAM_MAX_AGE < now:
            return "replayed"  # a new stream from more than a minute ago: a recording
        self._streams[stream] = timestamp
        self._latest = max(self._latest, timestamp)
        return "authentic"
