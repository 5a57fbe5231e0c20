"""docs/parameters.md is what the schema says (generated; regenerate with --write)."""

from __future__ import annotations

from twipr_bringup.tools.params_doc import DOC_PATH, render, sections


def test_the_parameters_page_is_current():
    assert DOC_PATH.read_text() == render(), (
        "docs/parameters.md is stale: run ./run python -m twipr_bringup.tools.params_doc --write")


def test_every_parameter_is_documented_with_a_description():
    names = [(title, spec.name) for title, sec in sections() for spec in sec.specs()]
    assert len(names) == len(set(names)) > 60  # a name once per section (or node)
    assert all(spec.description for _t, sec in sections() for spec in sec.specs())
    text = render()
    for name in ("robot.body_mass", "lqr.q", "reference.max_goal_distance", "clock_mode",
                 "plan_max_poses", "estimation.r_angle", "current_pi.design"):
        assert f"`{name}`" in text
