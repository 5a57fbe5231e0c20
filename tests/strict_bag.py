"""Read a bag with rosbags, the strict third-party reader (a dev dependency).

rosbags has its own Jazzy type store and rejects a CDR record whose size is not the size
of its encoding ("CDR message size mismatch"), and an MCAP file without its end.
"""

from __future__ import annotations

from pathlib import Path


def rosbags_read(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Every message of a bag through rosbags, by topic: (log time [ns], raw bytes).

    Each record is deserialized (which raises on a size mismatch); the bytes are also
    re-serialized by rosbags and must come out the same length."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    out: dict[str, list[tuple[int, bytes]]] = {}
    with AnyReader([bag], default_typestore=store) as r:
        for conn, t, raw in r.messages():
            msg = r.deserialize(raw, conn.msgtype)
            again = store.serialize_cdr(msg, conn.msgtype)
            if len(again) != len(raw):
                raise AssertionError(f"{conn.topic}: {len(raw)} bytes, rosbags encodes "
                                     f"{len(again)}")
            out.setdefault(conn.topic, []).append((t, bytes(raw)))
    return out



def private_domain() -> int:
    """A ROS_DOMAIN_ID no other test uses at the same time (tests/domains.py: a fresh
    graph-run domain, outside every xdist worker's)."""
    from domains import fresh_domain

    return fresh_domain()
