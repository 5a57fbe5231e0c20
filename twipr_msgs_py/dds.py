"""The DDS environment of the graph's processes: the loopback profile (no ROS import).

Under `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` Fast DDS still binds sockets on 0.0.0.0
(REFERENCE §13), so "this host only" is done by `LOOPBACK_PROFILE` instead: UDPv4 on
127.0.0.1 with unicast discovery of the domain's first 32 participants, and shared
memory; the range becomes SYSTEM_DEFAULT, so the RMW applies the profile as it is (under
LOCALHOST it adds a transport of its own on 0.0.0.0). Under another range or with peers
(`--network subnet`, `--peer`) the processes must listen where the user asked, so the
profile is taken away again (only ours: a profile the user chose is always kept).
docs/safety.md says what each mode exposes.
"""

from __future__ import annotations

from collections.abc import MutableMapping
from pathlib import Path

__all__ = ["LOOPBACK_PROFILE", "MAX_DOMAIN_ID", "PROFILE_VARS", "RANGE",
           "apply_loopback_profile", "discovery_label", "domain_id_error",
           "loopback_profile_in_force"]

LOOPBACK_PROFILE = Path(__file__).resolve().parent / "fastdds_loopback.xml"
# Fast DDS 2.x reads the first, 3.x the second; a user's own profile is in either
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
_PROFILE_RANGE = "SYSTEM_DEFAULT"  # the range that lets the profile decide
MAX_DOMAIN_ID = 232
"""The largest ROS_DOMAIN_ID Fast DDS can use: its UDP ports are 7400 + 250·domain + ...,
and they must stay below 65536."""


def domain_id_error(env: MutableMapping[str, str]) -> str | None:
    """Why `env`'s ROS_DOMAIN_ID cannot be used (None: unset, or 0-232)."""
    text = env.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return None
    try:
        value = int(text)
    except ValueError:
        return f"ROS_DOMAIN_ID={text!r} is not a whole number (0-{MAX_DOMAIN_ID})"
    if not 0 <= value <= MAX_DOMAIN_ID:
        return (f"ROS_DOMAIN_ID={value} is outside 0-{MAX_DOMAIN_ID}, the domains Fast DDS "
                "can use (its UDP ports run out above)")
    return None


def _ours(value: str | None) -> bool:
    return bool(value) and Path(value).resolve() == LOOPBACK_PROFILE  # type: ignore[arg-type]


def loopback_profile_in_force(env: MutableMapping[str, str]) -> bool:
    """Whether `env` runs the processes on the loopback profile."""
    return _ours(env.get(PROFILE_VARS[0])) and env.get(RANGE) == _PROFILE_RANGE


def apply_loopback_profile(env: MutableMapping[str, str]) -> bool:
    """Put `env` on the loopback profile when discovery stays on this host (range
    LOCALHOST or unset, no ROS_STATIC_PEERS) and the user set no profile of their own;
    take ours away otherwise (the range back to LOCALHOST if it was ours). Returns
    whether the loopback profile is in force."""
    was_ours = loopback_profile_in_force(env)
    local = (env.get(RANGE, "LOCALHOST") == "LOCALHOST" or was_ours) \
        and not env.get("ROS_STATIC_PEERS")
    users = [v for v in PROFILE_VARS if env.get(v) and not _ours(env.get(v))]
    if local and not users:
        env[PROFILE_VARS[0]] = str(LOOPBACK_PROFILE)
        env[RANGE] = _PROFILE_RANGE
        return True
    for var in PROFILE_VARS:
        if _ours(env.get(var)):
            del env[var]
    if was_ours:
        env[RANGE] = "LOCALHOST"
    return False


def discovery_label(env: MutableMapping[str, str]) -> str:
    """The discovery in force, for a log line ("LOCALHOST (loopback profile)", "SUBNET")."""
    if loopback_profile_in_force(env):
        return "LOCALHOST (loopback profile: every socket on 127.0.0.1)"
    return env.get(RANGE, "LOCALHOST")
