"""The Python package `cgd` end to end: scenarios, the planner from the shipped checkpoints,
the expert, check, simulate, and bad input refused as ValueError with the CLI's one-line
messages. Run from `.ci/run` (after `cargo test --workspace`), or `pytest crates/python/tests`
after `pip install ./crates/python`."""

import json
import math
import os
import pathlib
import shutil

import numpy as np
import pytest

import cgd

REPO = pathlib.Path(__file__).resolve().parents[3]


@pytest.fixture(autouse=True)
def outside_the_repository(tmp_path, monkeypatch):
    """Every test runs in an empty directory: the shipped checkpoints come from the package."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture
def ddpm(outside_the_repository):
    return cgd.Planner()


def test_a_scenario_is_the_json_of_formats_md_and_the_same_for_the_same_seed():
    s = cgd.scenario("id", 3)
    assert s == cgd.scenario("id", 3) != cgd.scenario("id", 4)
    assert set(s) >= {"start", "goal", "limits"}
    assert json.loads(json.dumps(s)) == s  # plain lists, no numpy inside a scenario
    assert set(cgd.DISTRIBUTIONS) == {"id", "ood-goal", "ood-tight", "id-multi-3", "id-multi-5",
                                  "id-forest"}
    for d in cgd.DISTRIBUTIONS:
        cgd.scenario(d, 0)


def test_the_default_planner_plans_a_certified_plan_with_numpy_trajectories(ddpm):
    assert ddpm.student == "ddpm"
    assert ddpm.checkpoint == "embedded:ddpm"
    plan = ddpm.plan(cgd.scenario("id", 0))
    assert plan["status"] == "feasible"
    position = plan["trajectory"]["position"]
    assert isinstance(position["control_points"], np.ndarray)
    assert position["control_points"].shape == (10, 3)
    assert plan["trajectory"]["yaw"]["control_points"].shape == (9,)
    knots = position["knots"]
    assert knots.ndim == 1 and np.all(np.diff(knots) >= 0)
    assert knots[-1] == pytest.approx(plan["trajectory"]["t_final"])
    metrics = plan["metrics"]
    assert metrics["collision"] is False and metrics["dynamic_violation"] is False
    assert math.isfinite(metrics["cost"])
    assert plan["start_step"] == 1
    timing = plan["timing"]
    assert timing["total_ms"] > 0
    assert set(timing) == {"broad_phase_ms", "network_ms", "goal_ms", "tf_guide_ms",
                           "collision_guide_ms", "qp_ms", "metrics_ms", "total_ms"}
    assert len(plan["rollouts"]) == 8
    assert all(r["status"]["kind"] in {"ok", "qp_failed", "uncertified", "non_finite"}
               for r in plan["rollouts"])
    # the same seed, the same plan; check recomputes it and verifies its certificate
    again = ddpm.plan(cgd.scenario("id", 0))
    assert np.array_equal(again["trajectory"]["position"]["control_points"],
                          position["control_points"])
    report = cgd.check(plan)
    assert report["passed"] and report["certificate"] == "valid"
    assert report["cost"] == pytest.approx(metrics["cost"])


def test_a_plan_written_with_to_json_is_checked_from_its_file(ddpm, tmp_path):
    plan = ddpm.plan(cgd.scenario("id", 1), seed=5)
    path = tmp_path / "plan.json"
    path.write_text(cgd.to_json(plan))
    assert cgd.check(path)["passed"]
    assert cgd.check(str(path))["certificate"] == "valid"
    # a claim the recomputation contradicts fails the check, naming it
    lie = json.loads(path.read_text())
    lie["metrics"]["collision"] = True
    report = cgd.check(lie)
    assert not report["passed"]
    assert any("claim collision = true" in f for f in report["failures"])


def test_the_mlp_plans_and_the_expert_gives_every_mode():
    s = cgd.scenario("id", 2)
    mlp = cgd.Planner("mlp", rollouts=4, modules="goal,qp,safe")
    plan = mlp.plan(s)
    assert mlp.student == "mlp" and plan["student"] == "mlp"
    assert plan["modules"] == "goal,qp,safe"
    assert len(plan["rollouts"]) == 4
    expert = cgd.expert(s, all_modes=True)
    assert expert["planner"] == "expert"
    assert len(expert["modes"]) >= 1
    assert isinstance(expert["modes"][0]["trajectory"]["position"]["knots"], np.ndarray)
    assert cgd.check(expert)["passed"]


def test_a_checkpoint_directory_plans_like_the_shipped_copy(tmp_path):
    copy = tmp_path / "mine"
    shutil.copytree(REPO / "checkpoints" / "mlp", copy,
                    ignore=shutil.ignore_patterns("model-*", "optimizer-*", "losses*"))
    s = cgd.scenario("id", 4)
    mine = cgd.Planner(copy)
    assert mine.checkpoint == str(copy)
    shipped = cgd.Planner("mlp").plan(s)
    assert np.array_equal(mine.plan(s)["trajectory"]["position"]["control_points"],
                          shipped["trajectory"]["position"]["control_points"])


def bad_checkpoints(tmp_path):
    """(directory, what the message says) for a missing, an incomplete, a newer and a
    wrong-kind checkpoint."""
    source = REPO / "checkpoints" / "mlp"
    incomplete = tmp_path / "incomplete"
    incomplete.mkdir()
    no_weights = tmp_path / "no-weights"
    no_weights.mkdir()
    shutil.copy(source / "checkpoint.json", no_weights)
    newer = tmp_path / "newer"
    newer.mkdir()
    meta = json.loads((source / "checkpoint.json").read_text())
    meta["format_version"] = 3
    meta["a_field_of_version_3"] = True
    (newer / "checkpoint.json").write_text(json.dumps(meta))
    kind = tmp_path / "kind"
    kind.mkdir()
    meta["format_version"] = 1
    del meta["a_field_of_version_3"]
    meta["student_kind"] = "transformer"
    (kind / "checkpoint.json").write_text(json.dumps(meta))
    return [
        (tmp_path / "missing", "no checkpoint: no such file or directory"),
        (incomplete, "incomplete: it holds no checkpoint.json"),
        (no_weights, "incomplete: its inference weights inference-e0300.bpk"),
        (newer, "format_version`: 3 is newer than this build of cgd reads (2)"),
        (kind, "field `student_kind`: unknown variant `transformer`"),
    ]


def test_bad_checkpoints_are_one_line_value_errors(tmp_path):
    for directory, wanted in bad_checkpoints(tmp_path):
        with pytest.raises(ValueError) as e:
            cgd.Planner(directory).plan(cgd.scenario())
        message = str(e.value)
        assert message.startswith("checkpoint: ") and wanted in message, message
        assert str(directory) in message and "\n" not in message


@pytest.mark.parametrize("call, wanted", [
    (lambda: cgd.Planner(rolouts=3), "Planner options: field `rolouts`: unknown field `rolouts`"),
    (lambda: cgd.Planner(rollouts=0), "rollouts: "),
    (lambda: cgd.Planner(rollouts=-1), "Planner options: field `rollouts`: invalid value"),
    (lambda: cgd.Planner("mlp", start_step=2), "start_step: applies to a DDPM student only"),
    (lambda: cgd.Planner("mlp", all_steps=True), "all_steps: embedded:mlp is an MLP"),
    (lambda: cgd.Planner(start_step=7), "start_step: 7 is beyond the student's 5 denoising"),
    (lambda: cgd.Planner(modules="fast"), "modules: "),
    (lambda: cgd.Planner(scheduler="euler"), "Planner options: field `scheduler`"),
    (lambda: cgd.Planner(config="nope.toml"), "nope.toml: "),
    (lambda: cgd.Planner(checkpoint=3), "checkpoint: give a path or a shipped name"),
    (lambda: cgd.scenario("nope"), "distribution: unknown distribution `nope`"),
    (lambda: cgd.check("missing.json"), "missing.json: cannot read"),
    (lambda: cgd.check({"scenario": {}}), "plan: field `scenario"),
    (lambda: cgd.expert({"start": 1}), "scenario: field `start`: invalid type"),
    (lambda: cgd.expert(dict(cgd.scenario(), goal=[float("nan"), 0, 0])), "scenario: Out of range float"),
    (lambda: cgd.expert(dict(cgd.scenario(), goal=[0.0, 0.0, 0.0])), "scenario: "),
    (lambda: cgd.expert(cgd.scenario(), config="nope.toml"), "nope.toml: "),
    (lambda: cgd.simulate("nope.toml"), "nope.toml: "),
    (lambda: cgd.simulate(REPO / "configs/sim/single.toml", episodes=0), "episodes: must be in 1..=100000"),
    (lambda: cgd.to_json({"x": object()}), "value: a value of type object is not JSON"),
])
def test_bad_input_is_a_value_error_with_one_line(call, wanted):
    with pytest.raises(ValueError) as e:
        call()
    message = str(e.value)
    assert message.startswith(wanted), message
    assert "\n" not in message


def test_a_planner_refuses_a_bad_scenario_and_still_plans(ddpm):
    s = cgd.scenario("id", 0)
    with pytest.raises(ValueError, match=r"^scenario: field `goal`"):
        ddpm.plan(dict(s, goal="far"))
    with pytest.raises(ValueError, match=r"^scenario: "):
        ddpm.plan(dict(s, goal=[1e300, 0, 0]))
    assert ddpm.plan(s)["status"] == "feasible"


def test_simulate_flies_one_episode_and_returns_the_summary(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(
        (REPO / "configs/sim/single.toml").read_text().replace('output = "results/sim/single"',
                                                                 'output = "flights"'))
    summary = cgd.simulate(config, rows=["mlp-every-module"], episodes=1, seed=3)
    assert summary["episodes"] == 1 and summary["seed"] == 3
    (row,) = summary["rows"]
    assert row["checkpoint"] == "embedded:mlp-flight"
    assert row["episodes"] == 1
    assert (row["success_pct"] + row["collision_pct"] + row["timeout_pct"] + row["stuck_pct"]
            + row["failure_pct"]) == 100
    assert (tmp_path / "flights" / "summary.json").is_file()
    with pytest.raises(ValueError, match="--rows: "):
        cgd.simulate(config, rows=["no-such-row"], episodes=1, out=tmp_path / "other")
