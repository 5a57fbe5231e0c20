"""ROS_DOMAIN_IDs for a test run: one per pytest process, fresh ones for graph runs.

A run takes a base domain (from the caller's ROS_DOMAIN_ID, else the pid, folded into 1-52);
each pytest-xdist worker gets base + its index, so workers never hear each other; the
end-to-end graph runs take fresh domains from a range that no worker uses.
"""

from __future__ import annotations

import itertools
import os

WORKER_SLOTS = 8  # workers per run that get a domain of their own
_FRESH_FIRST, _FRESH_COUNT = 60, 40  # graph runs use domains 60..99
_counter = itertools.count()


def assign_worker_domain() -> int:
    """Set ROS_DOMAIN_ID of this pytest process (master or xdist worker); returns it."""
    # the caller's ROS_DOMAIN_ID picks the block (any value: 231 too), folded into 1..52 so
    # that base + worker stays below the graph runs' domains and inside Fast DDS's 0-232
    span = _FRESH_FIRST - WORKER_SLOTS - 1
    seed = os.environ.get("ROS_DOMAIN_ID") or str(os.getpid())
    base = int(os.environ.setdefault(
        "TWIPR_TEST_DOMAIN_BASE",
        str(1 + (int(seed) if seed.isdigit() else os.getpid()) % span)))
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")  # "gw0", "gw1", ...
    index = int(worker[2:]) + 1 if worker.startswith("gw") else 0
    domain = base + index % WORKER_SLOTS
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    return domain


_NODE_FIRST, _NODE_PER_WORKER = 100, 16  # node tests: 100 + 16 per worker slot (..227)
_node_counter = itertools.count()


def node_test_domain() -> int:
    """A ROS_DOMAIN_ID for one node test: its worker's own block of 16, cycled, so a
    process a previous test left behind (still shutting down on a loaded host) is never
    heard by the next test."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    index = int(worker[2:]) + 1 if worker.startswith("gw") else 0
    slot = index % (WORKER_SLOTS)
    return _NODE_FIRST + slot * _NODE_PER_WORKER + next(_node_counter) % _NODE_PER_WORKER


_FRESH_PER_WORKER = _FRESH_COUNT // WORKER_SLOTS  # 5 graph-run domains per worker slot


def fresh_domain() -> int:
    """A ROS_DOMAIN_ID for one graph run: from this worker's own block of the graph-run
    range (no other worker's graph can be heard, as with a range shared by all workers,
    where two workers' runs could land on one domain), cycled from the run's base, and
    outside the workers' domains."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    index = int(worker[2:]) + 1 if worker.startswith("gw") else 0
    base = int(os.environ.get("TWIPR_TEST_DOMAIN_BASE", "0"))
    return (_FRESH_FIRST + (index % WORKER_SLOTS) * _FRESH_PER_WORKER
            + (base + next(_counter)) % _FRESH_PER_WORKER)
