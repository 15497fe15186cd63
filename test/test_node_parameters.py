"""The nodes' parameter rules (mpr_ros.nodes.parameters) and the level of their diagnostics
(msg_bridge.contract.counters_level), as plain functions; test_params_graph holds the nodes to them."""
import re

import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from msg_bridge.contract import counters_level
from mpr_ros.nodes.parameters import LIVE, descriptor, is_live, review
from conftest import REPO


def test_a_float_gets_a_floating_point_range_an_int_an_integer_range_and_both_are_read_only_unless_live():
    d = descriptor("epsilon", 0.0, "probability", live=True, value_range=(0.0, 1.0))
    assert not d.read_only and d.description == "probability" and not d.integer_range
    (r,) = d.floating_point_range
    assert (r.from_value, r.to_value, r.step) == (0.0, 1.0, 0.0)
    d = descriptor("seed", 0, "seed", value_range=(0, 10))
    assert d.read_only and not d.floating_point_range
    (r,) = d.integer_range
    assert (r.from_value, r.to_value, r.step) == (0, 10, 1)
    d = descriptor("checkpoint", "", "file")
    assert d.read_only and not d.integer_range and not d.floating_point_range


def test_a_number_without_a_range_a_range_on_a_string_and_a_default_outside_it_are_refused():
    with pytest.raises(TypeError, match="parameter seed: a number is declared with its range"):
        descriptor("seed", 0, "seed")
    with pytest.raises(TypeError, match="only a number has a range"):
        descriptor("env", "push", "env", value_range=(0, 1))
    with pytest.raises(TypeError, match="only a number has a range"):
        descriptor("append", False, "flag", value_range=(0, 1))  # a bool is no number here
    with pytest.raises(ValueError, match=r"default 2.0 outside its range \[0.0, 1.0\]"):
        descriptor("epsilon", 2.0, "probability", value_range=(0.0, 1.0))


def test_review_refuses_what_is_not_live_passes_what_is_being_declared_and_asks_the_node_about_the_rest():
    declared = {"epsilon", "checkpoint"}
    assert review("agent_node", {"epsilon": 0.5}, declared) is None
    reason = review("agent_node", {"checkpoint": "/x"}, declared)
    assert "checkpoint of agent_node is read at start only" in reason and "live parameters: epsilon" in reason
    # not declared yet (the declaration itself), or rclpy's own such as use_sim_time: not ours to refuse
    assert review("agent_node", {"seed": 3, "use_sim_time": True}, declared) is None
    assert review("agent_node", {"epsilon": 0.5}, declared, lambda n, v: f"no {n} now") == "no epsilon now"
    assert review("recorder", {"output": "/b"}, {"output"}).endswith("(live parameters: none)")
    assert is_live("encoder_node", "novelty_threshold") and not is_live("encoder_node", "checkpoint")


def test_docs_graph_md_lists_the_live_parameters_of_each_node():
    text = (REPO / "docs" / "graph.md").read_text()
    rows = dict(re.findall(r"^\| (\w+) \| ([^|]+) \|", text, flags=re.M))
    for node, params in LIVE.items():
        assert set(re.findall(r"`(\w+)`", rows[node])) == set(params), node


def test_level_is_error_with_a_fault_warn_when_a_drop_or_timeout_rose_and_ok_otherwise():
    assert counters_level({"rejected": 3}, {"rejected": 3}) == (DiagnosticStatus.OK, "")
    assert counters_level({"rejected": 5, "rejected_bad_layout": 2}, {"rejected": 3}) == (
        DiagnosticStatus.WARN, "rejected +2")
    assert counters_level({"action_timeouts": 1, "dropped_write_failed": 4}, {}) == (
        DiagnosticStatus.WARN, "action_timeouts +1, dropped_write_failed +4")
    # what only counts work does not warn
    assert counters_level({"observations_processed": 9, "rejected": 0}, {"observations_processed": 1})[0] \
        == DiagnosticStatus.OK
    error = counters_level({"rejected": 9}, {}, fault="no checkpoint loaded")
    assert error == (DiagnosticStatus.ERROR, "no checkpoint loaded")
