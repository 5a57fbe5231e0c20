"""The DDS environment of the graph's processes: the loopback profile (no ROS import).

With the default discovery range (`ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`, no static
peers) Fast DDS still binds its sockets on every interface unless a profile restricts
them (REFERENCE §13). `LOOPBACK_PROFILE` does: UDPv4 on 127.0.0.1 and shared memory.
Under another range, or with peers (`--network subnet`, `--peer`), the processes must
listen where the user asked, so the profile is taken away again (only ours: a profile
the user chose is always kept). docs/safety.md says what each mode exposes.
"""

from __future__ import annotations

from collections.abc import MutableMapping
from pathlib import Path

__all__ = ["LOOPBACK_PROFILE", "PROFILE_VARS", "apply_loopback_profile"]

LOOPBACK_PROFILE = Path(__file__).resolve().parent / "fastdds_loopback.xml"
# Fast DDS 2.x reads the first, 3.x the second; a user's own profile is in either
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def _ours(value: str | None) -> bool:
    return bool(value) and Path(value).resolve() == LOOPBACK_PROFILE  # type: ignore[arg-type]


def apply_loopback_profile(env: MutableMapping[str, str]) -> bool:
    """Point `env` at the loopback profile when discovery stays on this host (range
    LOCALHOST, no ROS_STATIC_PEERS) and no profile of the user's is set; take ours away
    otherwise. Returns whether the loopback profile is in force."""
    local = (env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST") == "LOCALHOST"
             and not env.get("ROS_STATIC_PEERS"))
    users = [v for v in PROFILE_VARS if env.get(v) and not _ours(env.get(v))]
    for var in PROFILE_VARS:
        if _ours(env.get(var)) and (not local or users):
            del env[var]
    if local and not users:
        env[PROFILE_VARS[0]] = str(LOOPBACK_PROFILE)
        return True
    return False
