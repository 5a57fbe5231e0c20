"""Scenario files: a run (or a batch of runs) and its expected outcome in one YAML file.

A scenario names goals with times, pushes, `set` overrides on the params file, seeds,
the current-PI design(s), the duration and what must come out (`expect`). This module
is the file: its keys declared with the parameter schema (`TopKeys`, `GoalKeys`,
`PushKeys`, `ExpectKeys`), `load_scenario` (one line naming the file, the key and the
reason on error) and `Scenario` (its runs as batch specs, the Monte Carlo draws of its
`spread` block). The runs without ROS, their statistics and figures are
`twipr_bringup.offline.scenario_run`; the runs through the node graph
`twipr_bringup.session.scenario_graph`; the command line `twipr-scenario`
`twipr_bringup.session.scenario_cli`. Format reference: docs/scenarios.md. Shipped
scenarios live in twipr_bringup/scenarios/ and can be named without the path
(`twipr-scenario line_1m`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from twipr_bringup.graph import DEFAULT_PARAMS_FILE
from twipr_bringup.metrics import (
    LEAN_NAME,
    lean_abs_max_deg,
)
from twipr_bringup.offline.batch import RunSpec
from twipr_control.pi_design import DESIGN_NAMES
from twipr_msgs_py.errors import TwiprError
from twipr_msgs_py.params.file import ParamsFileError, load_rcl_yaml, read_params_file
from twipr_msgs_py.params.overrides import apply_values, parse_set
from twipr_msgs_py.params.schema import ParamSpec, Section, param

__all__ = [
    "SCENARIO_DIR",
    "Expect",
    "Goal",
    "Push",
    "Scenario",
    "ScenarioError",
    "Spread",
    "load_scenario",
    "scenario_path",
    "shipped_scenarios",
]

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
MAX_RUNS = 100_000  # --runs bound (a typo guard)
MAX_DURATION = 3600.0  # [s] simulated
EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2
EXIT_INTERRUPTED = 130  # Ctrl-C: the shell's code for SIGINT

TOP_KEYS = ("name", "description", "params", "pi", "seeds", "duration", "goals", "pushes",
            "set", "expect", "spread", "spread_seed")
DISTRIBUTIONS = ("uniform", "normal")


class ScenarioError(TwiprError, ValueError):
    """A scenario file that cannot run: one line 'FILE: key: reason'."""


# --------------------------------------------------------------------------- the declarations
# Each scalar of a scenario file is declared once with the parameter schema
# (twipr_msgs_py.params.schema: type, unit, range), and checked by it; what spans several
# keys (a goal's time against the duration, yaw or yaw_deg) is checked by load_scenario.


@dataclass(frozen=True)
class TopKeys(Section):
    """The scenario file's top-level scalars."""

    name: str = param("", "", "the scenario's name (default: the file's stem)")
    description: str = param("", "", "what the scenario shows, first line for --list")
    duration: float = param(5.0, "s", "simulated time of each run", 1e-9, MAX_DURATION)
    spread_seed: int = param(0, "", "seed of the Monte Carlo draws", 0)
    params: str = param("", "", "params file, relative to the scenario file")
    seeds: int = param(0, "", "the noise seed, or a list of them", 0)


@dataclass(frozen=True)
class GoalKeys(Section):
    """One entry of `goals` (x and y required; yaw [rad] or yaw_deg [deg])."""

    t: float = param(0.0, "s", "sim time the goal is sent at", 0.0, MAX_DURATION)
    x: float = param(0.0, "m", "goal X in the odom frame")
    y: float = param(0.0, "m", "goal Y in the odom frame")
    yaw: float = param(0.0, "rad", "goal heading")
    yaw_deg: float = param(0.0, "deg", "goal heading")


@dataclass(frozen=True)
class PushKeys(Section):
    """One entry of `pushes` (every key required)."""

    t: float = param(0.0, "s", "sim time the push starts", 0.0, MAX_DURATION)
    force: float = param(0.0, "N", "force along the body's forward axis")
    duration: float = param(0.1, "s", "how long the force acts", 1e-9, MAX_DURATION)


@dataclass(frozen=True)
class ExpectKeys(Section):
    """The `expect` block (the keys given are checked; see `Expect`)."""

    reached: bool = param(True, "", "ends within 2 cm / 2 deg of the last goal")
    fallen: bool = param(False, "", "|pitch from gravity| passed the crash angle")
    final_error_max: float = param(0.02, "m", "distance from the last goal at the end", 1e-9)
    reach_time_max: float = param(3.6, "s", "from the first goal into the band for good",
                                  1e-9)
    pitch_max_deg: float = param(3.0, "deg", "|pitch from gravity| bound over the run", 1e-9)
    yaw_max_deg: float = param(0.3, "deg", "|yaw| bound over the run", 1e-9)


GOAL_KEYS = tuple(sp.name for sp in GoalKeys.specs())
PUSH_KEYS = tuple(sp.name for sp in PushKeys.specs())
EXPECT_KEYS = tuple(sp.name for sp in ExpectKeys.specs())


def _spec(section: type[Section], key: str, name: str) -> ParamSpec:
    spec = next(s for s in section.specs() if s.name == key)
    return dataclasses.replace(spec, name=name)


# --------------------------------------------------------------------------- the format


@dataclass(frozen=True)
class Goal:
    """A goal pose sent at sim time t [s]: X, Y [m], yaw [rad] in odom."""

    t: float
    x: float
    y: float
    yaw: float = 0.0

    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.yaw)


@dataclass(frozen=True)
class Push:
    """A horizontal push on the body: force [N] along its forward axis from t [s] for
    duration [s] (the /disturbance convention of twipr_msgs_py.topics.DISTURBANCE)."""

    t: float
    force: float
    duration: float

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.t, self.force, self.duration)


@dataclass(frozen=True)
class Expect:
    """What one run must show; None = not checked. Angles in degrees, as the metrics.

    reached: the robot ends (and stays) within 2 cm / 2° of the last goal (True) or not
    (False); fallen: |pitch from gravity| passed the crash angle (safety.crash_angle);
    final_error_max [m]: distance from the last goal at the end; reach_time_max [s]: from
    the first goal to entering the 2 cm band of the last one for good; pitch_max_deg:
    |pitch| bound over the whole run, measured from gravity (`lean_abs_max_deg`);
    yaw_max_deg: |yaw| bound.
    """

    reached: bool | None = None
    fallen: bool | None = None
    final_error_max: float | None = None
    reach_time_max: float | None = None
    pitch_max_deg: float | None = None
    yaw_max_deg: float | None = None

    def failures(self, m: Mapping[str, Any]) -> list[str]:
        """Reasons why the `run_metrics` result `m` misses this expectation ([] = met)."""
        out = []
        reach = m["reach_time_s"]
        if self.fallen is not None and bool(m["fallen"]) != self.fallen:
            out.append("the robot fell" if m["fallen"] else "the robot did not fall")
        if self.reached is not None and (reach is not None) != self.reached:
            out.append("the goal was not reached" if self.reached else "the goal was reached")
        err = m["final_position_error_m"]
        if self.final_error_max is not None and not err <= self.final_error_max:
            out.append(f"final error {100 * err:.2f} cm > {100 * self.final_error_max:g} cm")
        if self.reach_time_max is not None and not (reach is not None
                                                    and reach <= self.reach_time_max):
            out.append(f"reach time {'none' if reach is None else f'{reach:.3f} s'} > "
                       f"{self.reach_time_max:g} s")
        pitch = lean_abs_max_deg(m)
        if self.pitch_max_deg is not None and not pitch <= self.pitch_max_deg:
            out.append(f"|{LEAN_NAME}| {pitch:.2f} deg > {self.pitch_max_deg:g} deg")
        yaw = max(abs(m["yaw_min_deg"]), abs(m["yaw_max_deg"]))
        if self.yaw_max_deg is not None and not yaw <= self.yaw_max_deg:
            out.append(f"|yaw| {yaw:.3f} deg > {self.yaw_max_deg:g} deg")
        return out

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in EXPECT_KEYS if getattr(self, k) is not None}


@dataclass(frozen=True)
class Spread:
    """One Monte Carlo spread: `key` (a dotted parameter) drawn per run.

    uniform: a, b = low, high; normal: a, b = mean, std. relative: the draw multiplies the
    nominal value (the params file's after `set`) instead of replacing it.
    """

    key: str
    dist: str
    a: float
    b: float
    relative: bool = False

    def draw(self, rng: np.random.Generator, nominal: float | None) -> float:
        v = float(rng.uniform(self.a, self.b) if self.dist == "uniform"
                  else rng.normal(self.a, self.b))
        if self.relative:
            assert nominal is not None
            v *= nominal
        return v

    def to_dict(self) -> dict[str, Any]:
        return {self.dist: [self.a, self.b], **({"relative": True} if self.relative else {})}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file (see `load_scenario`)."""

    path: Path
    name: str
    description: str
    designs: tuple[str, ...]
    seeds: tuple[int, ...]
    duration: float  # [s]
    goals: tuple[Goal, ...]
    pushes: tuple[Push, ...]
    sets: tuple[tuple[str, Any], ...]
    config: dict[str, Any] = field(repr=False)  # the merged, validated params mapping
    expect: Expect = Expect()
    spread: tuple[Spread, ...] = ()
    spread_seed: int = 0
    params_file: Path | None = None

    def error(self, key: str, reason: str) -> ScenarioError:
        return ScenarioError(f"{self.path}: {key}: {reason}")

    def draws(self, n: int) -> list[dict[str, float]]:
        """n parameter draws of `spread`, reproducible from `spread_seed` (the same for
        every design: a paired comparison)."""
        rng = np.random.default_rng(self.spread_seed)
        out = []
        for _ in range(n):
            out.append({s.key: s.draw(rng, _lookup(self.config, s.key) if s.relative
                                      else None) for s in self.spread})
        return out

    def plan(self, runs: int | None = None) -> list[tuple[str, int, dict[str, float]]]:
        """(design, seed, parameter draw) of every run: without `runs` each design × each
        seed; with `runs` N per design, seed = first seed + i and draw i of `spread`."""
        if runs is None:
            return [(d, s, {}) for d in self.designs for s in self.seeds]
        draws = self.draws(runs)
        return [(d, self.seeds[0] + i, draws[i]) for d in self.designs for i in range(runs)]

    def config_for(self, draw: Mapping[str, float], where: str = "spread") -> dict[str, Any]:
        """The params mapping of one run: `config` with the draw applied, validated."""
        if not draw:
            return self.config
        cfg = apply_values(self.config, draw.items())
        _validate_config(cfg, self.path, where)
        return cfg

    def run_spec(self, design: str, seed: int, draw: Mapping[str, float] | None = None,
                 where: str = "spread") -> RunSpec:
        """The batch runner's spec of one run."""
        from twipr_sim.params import params_from_mapping

        cfg = self.config_for(draw or {}, where)
        return RunSpec(seed=seed, pi=design, goal=self.goals[-1].pose, duration=self.duration,
                       t_goal=self.goals[0].t, params=params_from_mapping(cfg), config=cfg,
                       goals=tuple((g.t, g.pose) for g in self.goals),
                       pushes=tuple(p.as_tuple() for p in self.pushes))

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "file": str(self.path), "description": self.description,
                "pi": list(self.designs), "seeds": list(self.seeds),
                "duration": self.duration,
                "goals": [{"t": g.t, "x": g.x, "y": g.y, "yaw": g.yaw} for g in self.goals],
                "pushes": [{"t": p.t, "force": p.force, "duration": p.duration}
                           for p in self.pushes],
                "set": dict(self.sets), "expect": self.expect.to_dict(),
                "spread": {s.key: s.to_dict() for s in self.spread},
                "spread_seed": self.spread_seed}


def _lookup(cfg: Mapping[str, Any], key: str) -> Any:
    node: Any = cfg
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _validate_config(cfg: Mapping[str, Any], path: Path, where: str) -> None:
    """Every section checked as bringup checks a params file (one line on error); the
    nodes' own sections are declared in the cores, so no ROS is needed for it."""
    from twipr_bringup.params_check import check_mapping

    try:
        check_mapping(cfg)
    except (ValueError, TypeError) as exc:
        raise ScenarioError(f"{path}: {where}: {_one_line(exc)}") from exc


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return " ".join(text.split())


class _Reader:
    """The scenario mapping's structure and scalars, raising ScenarioError naming file and
    key; scalars are checked by their declaration (`TopKeys`, `GoalKeys`, ...)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, key: str, reason: str) -> ScenarioError:
        return ScenarioError(f"{self.path}: {key}: {reason}")

    def mapping(self, value: Any, key: str, known: Sequence[str]) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(key, f"must be a mapping, got {_show(value)}")
        unknown = [str(k) for k in value if k not in known]
        if unknown:
            raise self.fail(f"{key}.{unknown[0]}" if key else unknown[0],
                            f"unknown key (known: {', '.join(known)})")
        return value

    def value(self, section: type[Section], key: str, value: Any, where: str = "") -> Any:
        """`value` checked by `section`'s declaration of `key`, named `where` (default
        `key`) in the error: one line `FILE: WHERE ...`."""
        try:
            return _spec(section, key, where or key).check(value, ScenarioError)
        except ScenarioError as exc:
            raise ScenarioError(f"{self.path}: {exc}") from None

    def number(self, value: Any, where: str, default: Any = 0.0) -> Any:
        """`value` checked as an undeclared parameter of `default`'s type (a finite
        number; a bool for a bool default)."""
        try:
            return ParamSpec(where, default).check(value, ScenarioError)
        except ScenarioError as exc:
            raise ScenarioError(f"{self.path}: {exc}") from None

    def entry(self, section: type[Section], value: Any, where: str,
              required: Sequence[str] = ()) -> dict[str, Any]:
        """A mapping of `section`'s keys: unknown and missing (`required`) keys and each
        value checked; {key: clean value} of the keys given."""
        names = [sp.name for sp in section.specs()]
        given = self.mapping(value, where, names)
        for need in required:
            if need not in given:
                raise self.fail(f"{where}.{need}", "missing")
        return {k: self.value(section, k, v, f"{where}.{k}") for k, v in given.items()}

    def items(self, value: Any, key: str) -> list[Any]:
        if not isinstance(value, list):
            raise self.fail(key, f"must be a list, got {_show(value)}")
        return value


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def scenario_path(name: str | Path) -> Path:
    """A scenario file: a path, or the name of a shipped one (`line_1m`, `line_1m.yaml`)."""
    p = Path(name)
    if p.exists() or (p.suffix in (".yaml", ".yml") and p.parent != Path(".")):
        return p
    shipped = SCENARIO_DIR / (p.name if p.suffix else f"{p.name}.yaml")
    return shipped if shipped.exists() else p


def shipped_scenarios() -> list[Path]:
    """The scenario files shipped in twipr_bringup/scenarios/, sorted by name."""
    return sorted(SCENARIO_DIR.glob("*.yaml"))


def load_scenario(path: str | Path, extra_sets: Sequence[str] = ()) -> Scenario:
    """Read and validate a scenario file; `extra_sets` (``KEY=VALUE``, the command line's
    ``--set``) apply on top of the file's `set`.

    Raises
    ------
    ScenarioError
        One line naming the file, the key and the reason: a missing or unreadable file,
        YAML that is not a mapping, an unknown key, a value of the wrong type or out of
        range, a `set` or `spread` key the params sections reject.
    """
    path = scenario_path(path)
    rd = _Reader(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    try:  # read as a params file is read (rcl's scalars: `set` means what --set means)
        data = load_rcl_yaml(text)
    except ParamsFileError as exc:  # a duplicate key
        raise ScenarioError(f"{path}: {_one_line(exc)}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "yaml"
        raise ScenarioError(f"{path}: {where}: not valid YAML "
                            f"({getattr(exc, 'problem', None) or 'syntax error'})") from None
    if data is None:
        raise ScenarioError(f"{path}: the file is empty")
    data = rd.mapping(data, "", TOP_KEYS)

    name = rd.value(TopKeys, "name", data.get("name", path.stem))
    description = rd.value(TopKeys, "description", data.get("description", ""))
    duration = rd.value(TopKeys, "duration", data.get("duration", 5.0))

    # params file + set overrides, validated as bringup validates a params file
    params_file = None
    if "params" in data:
        params_file = Path(rd.value(TopKeys, "params", data["params"]))
        if not params_file.is_absolute():
            params_file = path.parent / params_file
    try:
        base = read_params_file(DEFAULT_PARAMS_FILE if params_file is None else params_file)
    except (ValueError, OSError) as exc:
        raise rd.fail("params", _one_line(exc)) from None
    sets_raw = data.get("set") or {}
    sets_map = rd.mapping(sets_raw, "set", list(sets_raw) if isinstance(sets_raw, Mapping)
                          else [])
    sets = tuple((str(k), v) for k, v in sets_map.items())
    try:
        sets += tuple(parse_set(item) for item in extra_sets)
        config = apply_values(base, sets)
    except (ValueError, TypeError) as exc:
        raise rd.fail("set", _one_line(exc)) from None
    _validate_config(config, path, "set" if sets else "params")

    # designs
    pi = data.get("pi", config.get("current_pi", {}).get("design", "robust"))
    pis = pi if isinstance(pi, list) else [pi]
    if not pis:
        raise rd.fail("pi", "must name at least one design")
    for j, d in enumerate(pis):
        key = f"pi[{j}]" if isinstance(pi, list) else "pi"
        if d not in DESIGN_NAMES:
            raise rd.fail(key, f"unknown design {_show(d)} (expected one of "
                               f"{', '.join(DESIGN_NAMES)})")
    if len(set(pis)) != len(pis):
        raise rd.fail("pi", "names a design twice")

    # seeds
    seeds_raw = data.get("seeds", config.get("seed", 0))
    if isinstance(seeds_raw, list):
        if not seeds_raw:
            raise rd.fail("seeds", "must hold at least one seed")
        seeds = tuple(rd.value(TopKeys, "seeds", s, f"seeds[{j}]")
                      for j, s in enumerate(seeds_raw))
    else:
        seeds = (rd.value(TopKeys, "seeds", seeds_raw),)

    # goals
    if "goals" not in data:
        raise rd.fail("goals", "missing (a list of {t, x, y, yaw})")
    goals_raw = rd.items(data["goals"], "goals")
    if not goals_raw:
        raise rd.fail("goals", "must hold at least one goal")
    goals: list[Goal] = []
    for j, g in enumerate(goals_raw):
        key = f"goals[{j}]"
        g = rd.entry(GoalKeys, g, key, required=("x", "y"))
        if "yaw" in g and "yaw_deg" in g:
            raise rd.fail(f"{key}.yaw_deg", "give yaw [rad] or yaw_deg [deg], not both")
        yaw = math.radians(g["yaw_deg"]) if "yaw_deg" in g else g.get("yaw", 0.0)
        t = g.get("t", 0.0)
        if t >= duration:
            raise rd.fail(f"{key}.t", f"{t:g} s is not before the end of the run "
                                      f"(duration {duration:g} s)")
        if goals and t <= goals[-1].t:
            raise rd.fail(f"{key}.t", f"{t:g} s is not after the previous goal's "
                                      f"{goals[-1].t:g} s")
        goals.append(Goal(t, g["x"], g["y"], yaw))

    # pushes
    pushes: list[Push] = []
    for j, p in enumerate(rd.items(data.get("pushes") or [], "pushes")):
        key = f"pushes[{j}]"
        p = rd.entry(PushKeys, p, key, required=PUSH_KEYS)
        t = p["t"]
        if t >= duration:
            raise rd.fail(f"{key}.t", f"{t:g} s is not before the end of the run "
                                      f"(duration {duration:g} s)")
        pushes.append(Push(t, p["force"], p["duration"]))

    # expectation
    if "expect" not in data:
        raise rd.fail("expect", "missing (what counts as success, e.g. {reached: true, "
                                "final_error_max: 0.02})")
    ex = rd.entry(ExpectKeys, data["expect"], "expect")
    if not ex:
        raise rd.fail("expect", "must check at least one of " + ", ".join(EXPECT_KEYS))
    expect = Expect(**ex)

    # Monte Carlo spread
    spread: list[Spread] = []
    sp_raw = data.get("spread") or {}
    if not isinstance(sp_raw, Mapping):
        raise rd.fail("spread", f"must be a mapping of parameter -> distribution, got "
                                f"{_show(sp_raw)}")
    for k, spec in sp_raw.items():
        key = f"spread.{k}"
        spec = rd.mapping(spec, key, (*DISTRIBUTIONS, "relative"))
        dists = [d for d in DISTRIBUTIONS if d in spec]
        if len(dists) != 1:
            raise rd.fail(key, "give exactly one of uniform: [low, high] or normal: "
                               "[mean, std]")
        dist = dists[0]
        pair = spec[dist]
        if not isinstance(pair, list) or len(pair) != 2:
            raise rd.fail(f"{key}.{dist}", f"must be a list of two numbers, got {_show(pair)}")
        a = rd.number(pair[0], f"{key}.{dist}[0]")
        b = rd.number(pair[1], f"{key}.{dist}[1]")
        if dist == "uniform" and not a <= b:
            raise rd.fail(f"{key}.uniform", f"low {a:g} is above high {b:g}")
        if dist == "normal" and b < 0.0:
            raise rd.fail(f"{key}.normal", f"std {b:g} is negative")
        relative = rd.number(spec.get("relative", False), f"{key}.relative", False)
        nominal = _lookup(config, str(k))
        if nominal is None or isinstance(nominal, Mapping):
            raise rd.fail(key, "not a parameter of the params file (after set); spread "
                               "keys are dotted parameter names such as robot.body_mass")
        if relative and (isinstance(nominal, bool) or not isinstance(nominal, int | float)):
            raise rd.fail(f"{key}.relative", f"the nominal value {_show(nominal)} is not "
                                             "a number")
        spread.append(Spread(str(k), dist, a, b, relative))
    spread_seed = rd.value(TopKeys, "spread_seed", data.get("spread_seed", 0))

    return Scenario(path=path, name=name, description=description, designs=tuple(pis),
                    seeds=seeds, duration=duration, goals=tuple(goals), pushes=tuple(pushes),
                    sets=sets, config=config, expect=expect, spread=tuple(spread),
                    spread_seed=spread_seed, params_file=params_file)


def scenario_names(paths: Iterable[Path] | None = None) -> list[str]:
    """Names (file stems) of the shipped scenarios."""
    return [p.stem for p in (shipped_scenarios() if paths is None else paths)]

