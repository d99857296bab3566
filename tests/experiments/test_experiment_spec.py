"""The experiment spec: the paper's defaults, the implied Default method, the loader's errors, seeds and ids."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from services.orchestrator.engine.spec import Method
from services.orchestrator.experiments.spec import (
    MAX_SEED,
    ExperimentSpec,
    SpecError,
    check_experiment_id,
    implied_notes,
    load_spec,
    read_spec_file,
    repeat_seeds,
    search_run_id,
)

RUN_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"  # the API's (services/orchestrator/api/routes/common.py)


def test_defaults_are_the_papers_protocol():
    spec = ExperimentSpec(name="paper", tasks=["ant"])
    assert spec.methods == [Method.D2C, Method.EUREKA, Method.BO, Method.ROBOMORE, Method.DEFAULT]
    assert spec.seeds == [0, 1, 2] and spec.repeats == 5 and spec.crossover is True
    assert (spec.rounds, spec.designs, spec.rewards, spec.budget, spec.llm) == (5, 4, 4, "paper", "offline")
    run = spec.run_spec("ant", "eureka", 2)
    assert (run.task, run.method, run.seed, run.rounds, run.candidates_per_round) == ("ant", Method.EUREKA, 2, 5, 16)


def test_default_is_added_when_missing_and_the_user_is_told():
    spec = ExperimentSpec(name="x", tasks=["swimmer"], methods=["d2c", "bo"])
    assert spec.methods == [Method.D2C, Method.BO, Method.DEFAULT]
    assert implied_notes({"methods": ["d2c", "bo"]}) == [
        "methods: added default (normalisation divides by the Default score of each seed)"]
    assert implied_notes({"methods": ["default", "d2c"]}) == [] and implied_notes({}) == []
    # Default's searches run first for each task: each seed's normaliser is there early.
    assert [m.value for _, m, _ in spec.searches()[:3]] == ["default"] * 3


def test_physics_and_robustness_reach_every_search_and_retraining(tmp_path):
    from services.orchestrator.experiments.results import SearchResult
    from services.orchestrator.experiments.runner import plan_retrainings
    from shared.tasks import get_task

    default = ExperimentSpec(name="x", tasks=["hopper"], methods=["d2c"])
    run = default.run_spec("hopper", "d2c", 0)
    assert (default.physics, default.robustness, run.physics, run.robustness) == ("reference", "default",
                                                                                 "reference", "default")
    spec = ExperimentSpec(name="x", tasks=["hopper"], methods=["d2c"], physics="fast", robustness="off", repeats=2)
    run = spec.run_spec("hopper", "d2c", 0)
    assert (run.physics, run.robustness) == ("fast", "off")
    assert spec.identity()["physics"] == "fast"  # another profile is another experiment, not a resume
    search = SearchResult(task="hopper", method="d2c", seed=0, run_id="r", state="succeeded", best_candidate_id="c",
                          best_s=1.0, best_params=list(get_task("hopper").design_space.default))
    planned = plan_retrainings(spec, "e", [search], tmp_path)
    assert len(planned) == 2 * 5  # the final evaluation and the four cross-over conditions, 2 repeats each
    assert {(p.job.physics, p.job.robustness) for p in planned} == {("fast", "off")}


def test_crossover_needs_d2c():
    with pytest.raises(ValueError, match="crossover = true needs d2c among methods"):
        ExperimentSpec(name="x", tasks=["swimmer"], methods=["eureka"])
    assert ExperimentSpec(name="x", tasks=["swimmer"], methods=["eureka"], crossover=False).methods[-1] is Method.DEFAULT


def test_toml_and_yaml_give_the_same_spec(tmp_path):
    (tmp_path / "e.toml").write_text('name = "n"\ntasks = ["hopper", "ant"]\nmethods = ["d2c"]\nseeds = [3, 4]\n'
                                     'repeats = 2\ntrainer = "batched"\n')
    (tmp_path / "e.yaml").write_text("name: n\ntasks: [hopper, ant]\nmethods: [d2c]\nseeds: [3, 4]\nrepeats: 2\n"
                                     "trainer: batched\n")
    a, b = load_spec(tmp_path / "e.toml"), load_spec(tmp_path / "e.yaml")
    assert a == b and a.tasks == ["hopper", "ant"] and a.seeds == [3, 4] and a.trainer == "batched"


@pytest.mark.parametrize("body, expected", [
    ('name = "n"\ntasks = ["ant"]\nrepets = 3\n', r"repets: unknown field \(allowed: name, tasks, methods, seeds"),
    ('name = "n"\ntasks = ["octopus"]\n', r"tasks: unknown task 'octopus'; choose from: ant, "),
    ('name = "n"\ntasks = ["ant"]\nrepeats = 0\n', r"repeats: Input should be greater than or equal to 1 \(got 0\)"),
    ('name = "n"\ntasks = ["ant"]\nseeds = [1, 1]\n', r"seeds: 1 is listed twice; list each once"),
    ('name = "n"\ntasks = ["ant"]\nseeds = [-1]\n', r"seeds\.0: Input should be greater than or equal to 0"),
    ('name = "n"\ntasks = ["ant"]\nmethods = ["d2c", "magic"]\n', r"methods\.1: Input should be 'd2c', "),
    ('name = "n"\ntasks = ["ant"]\nbudget = "huge"\n', r"budget: Input should be 'smoke' or 'paper' \(got 'huge'\)"),
    ('tasks = ["ant"]\n', r"name: required field is missing"),
    ('name = "n"\ntasks = []\n', r"tasks: List should have at least 1 item"),
    ('name = "n"\ntasks = ["ant"\n', r"not valid TOML: "),
    ('name = "n"\ntasks = ["ant"]\nphysics = "exact"\n', r"physics: .*unknown physics profile 'exact'; choose one "
                                                          r"of: reference, fast"),
    ('name = "n"\ntasks = ["ant"]\nrobustness = "dr-wild"\n', r"robustness: unknown perturbation profile 'dr-wild' "
                                                               r"for task ant; choose one of: default, off, "),
])
def test_bad_specs_name_the_file_the_field_and_the_rule(tmp_path, body, expected):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    assert re.search(expected, message), message


def test_files_that_are_not_specs_are_refused(tmp_path):
    (tmp_path / "s.json").write_text("{}")
    with pytest.raises(SpecError, match=r"s\.json: unknown spec format '\.json'; use \.toml, \.yaml or \.yml"):
        read_spec_file(tmp_path / "s.json")
    (tmp_path / "s.yaml").write_text("- ant\n- hopper\n")
    with pytest.raises(SpecError, match=r"s\.yaml: the spec must be a mapping of fields .* got list"):
        read_spec_file(tmp_path / "s.yaml")
    (tmp_path / "t.yaml").write_text("name: [unclosed\n")
    with pytest.raises(SpecError, match=r"t\.yaml: not valid YAML"):
        read_spec_file(tmp_path / "t.yaml")
    with pytest.raises(SpecError, match=r"missing\.toml: cannot be read"):
        read_spec_file(tmp_path / "missing.toml")


def test_repeat_seeds_are_fresh_distinct_reproducible_and_shared_across_methods():
    seeds = repeat_seeds(0, 5)
    assert seeds == repeat_seeds(0, 5) and len(set(seeds)) == 5
    assert repeat_seeds(0, 3) == seeds[:3]  # more repeats extend the list, never reshuffle it
    assert all(0 <= s < MAX_SEED for s in seeds) and 0 not in seeds
    assert set(seeds).isdisjoint(repeat_seeds(1, 5))


def test_identity_ignores_how_to_compute_only():
    a = ExperimentSpec(name="x", tasks=["ant"], trainer="local")
    assert a.identity() == ExperimentSpec(name="x", tasks=["ant"], trainer="batched", max_batch=8).identity()
    assert a.identity() != ExperimentSpec(name="x", tasks=["ant"], repeats=3).identity()


def test_search_run_ids_fit_the_runs_table_and_the_api():
    longest = search_run_id("a" * 24, "half_cheetah", "single_agent", MAX_SEED)
    assert len(longest) <= 64 and re.match(RUN_ID_PATTERN, longest)
    assert search_run_id("e1", "ant", "d2c", 0) == "e1.ant.d2c.s0"
    for bad in ("", "has.dot", "x" * 25, "-lead", "sp ace"):
        with pytest.raises(ValueError, match="must be 1 to 24 letters, digits"):
            check_experiment_id(bad)


def test_the_example_specs_load():
    root = Path(__file__).resolve().parents[2] / "examples"
    paper = load_spec(root / "experiment-paper.toml")
    assert paper.tasks == ["ant", "half_cheetah", "hopper", "swimmer", "walker2d"] and paper.repeats == 5
    assert paper.identity() == ExperimentSpec(name=paper.name, tasks=paper.tasks).identity()  # the paper's defaults
    smoke = load_spec(root / "experiment-smoke.yaml")
    assert smoke.methods == [Method.D2C, Method.DEFAULT] and smoke.budget == "smoke"
