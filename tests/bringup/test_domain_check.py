"""One graph per domain and loopback means loopback, ROS-free: bringup's verdict on what
a look at the domain found (`domain_check.conflict`), the order of two runs, and the
loopback profile in a process's environment (`twipr_msgs_py.dds`)."""

from __future__ import annotations

from twipr_bringup.launch.domain_check import conflict, new_run
from twipr_msgs_py.dds import LOOPBACK_PROFILE, PROFILE_VARS, RANGE, apply_loopback_profile
from twipr_msgs_py.node.domain import DomainGraph
from twipr_msgs_py.topics import run_order, split_run, tag_run

ALL = ["twipr_plant", "twipr_current_pi", "twipr_estimator", "twipr_lqr"]
HALF_A, HALF_B = ["twipr_plant", "twipr_current_pi"], ["twipr_estimator", "twipr_lqr"]


def test_a_plant_host_refuses_beside_another_graph_and_names_its_run():
    run = {"run_id": "3f2a00000000", "host": "h", "started": "10:00:00", "started_ns": 5}
    graph = DomainGraph(nodes={"twipr_plant", "twipr_lqr"}, runs={"3f2a00000000": run},
                        ready={"3f2a00000000": {"twipr_lqr"}})
    why = conflict(graph, ALL)
    assert why and "another graph runs on ROS_DOMAIN_ID=" in why
    assert "run 3f2a00000000 (plant on host h, started at 10:00:00) with twipr_lqr" in why
    assert conflict(graph, HALF_A)  # a plant host, split or not
    assert "twipr_lqr already run(s)" in conflict(graph, ["twipr_lqr"])  # two of one node
    # only its nodes' ready heard so far (not the run config): named by that run id
    early = DomainGraph(ready={"3f2a00000000": {"twipr_lqr"}, "": {"twipr_recorder"}})
    assert "run 3f2a00000000 with twipr_lqr" in conflict(early, ALL)


def test_remote_halves_join_their_graph_and_an_empty_domain_is_free():
    assert conflict(DomainGraph(), ALL) is None
    # host B first: its nodes wait for a plant; host A brings it and they join its run
    assert conflict(DomainGraph(nodes=set(HALF_B), ready={"": {"twipr_recorder"}}),
                    HALF_A) is None
    # host A first: host B joins the run its plant announces
    one = DomainGraph(nodes=set(HALF_A), runs={"a": {"run_id": "a"}}, ready={"a": set(HALF_A)})
    assert conflict(one, HALF_B) is None
    two = DomainGraph(nodes={"twipr_plant"}, runs={"a": {"run_id": "a"}, "b": {"run_id": "b"}})
    assert "2 graphs run on" in conflict(two, HALF_B)


def test_runs_are_named_ordered_and_carried_as_node_and_run():
    first, second = new_run(), new_run()
    assert first["run_id"] != second["run_id"] and len(first["run_id"]) == 12
    assert run_order(first) < run_order(second)  # the later one refuses
    assert split_run(tag_run("twipr_lqr", first["run_id"])) == ("twipr_lqr", first["run_id"])
    assert split_run("/twipr_recorder") == ("twipr_recorder", "")  # a tool without runs


def test_the_loopback_profile_stands_for_localhost_and_goes_under_subnet_or_peers():
    env: dict[str, str] = {}
    assert apply_loopback_profile(env)
    assert env == {PROFILE_VARS[0]: str(LOOPBACK_PROFILE), RANGE: "SYSTEM_DEFAULT"}
    assert apply_loopback_profile(env)  # again: unchanged
    subnet = dict(env, **{RANGE: "SUBNET"})  # --network subnet: where the user asked
    assert not apply_loopback_profile(subnet) and subnet == {RANGE: "SUBNET"}
    peers = dict(env, ROS_STATIC_PEERS="10.0.0.2")
    assert not apply_loopback_profile(peers)
    assert peers == {RANGE: "LOCALHOST", "ROS_STATIC_PEERS": "10.0.0.2"}
    own = {RANGE: "LOCALHOST", PROFILE_VARS[1]: "/etc/my_profile.xml"}  # the user's: kept
    assert not apply_loopback_profile(own)
    assert own == {RANGE: "LOCALHOST", PROFILE_VARS[1]: "/etc/my_profile.xml"}
    text = LOOPBACK_PROFILE.read_text()
    assert "<address>127.0.0.1</address>" in text and "<type>SHM</type>" in text
