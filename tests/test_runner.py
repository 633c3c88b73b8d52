"""runner.py: the smoke grid runs and reports; a killed sweep resumes; failures are listed."""
import csv
import json
import os
import subprocess

import numpy as np
import pytest

import runner
from conftest import assert_refused, run_script_as_user


def read_report(runs):
    with open(os.path.join(runs, "report.csv")) as f:
        return list(csv.DictReader(f))


# the smoke grid trains BC for 3 epochs, so both rows name that variant
SMOKE_ROWS = {("CartPole-v1", "1", "bc (bc-epochs-3)", "2"), ("CartPole-v1", "1", "dril (bc-epochs-3)", "2")}


def cell_returns(runs):
    """(cell folder, BC and DRIL true returns) of every finished cell of a sweep."""
    found = {}
    for cell in sorted((runs / "CartPole-v1").iterdir()):
        with open(cell / "results.json") as f:
            returns = json.load(f)["returns"]
        found[cell.name] = (returns["bc"]["mean"], returns["dril"]["mean"])
    return found


@pytest.fixture(scope="module")
def smoke_local(tmp_path_factory):
    runs = tmp_path_factory.mktemp("local") / "smoke"
    out = run_script_as_user("runner.py", "--grid", "smoke", "--runs", runs, "--workers", 2, "--no-random")
    return runs, out


@pytest.mark.xdist_group("smoke")  # one worker runs the module's smoke grid for both
def test_smoke_grid_runs_and_reports(smoke_local, run_script):
    runs, out = smoke_local
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "2 cells" in out.stdout and "env steps" in out.stdout
    rows = read_report(runs)
    assert {(r["env"], r["num_trajs"], r["method"], r["seeds"]) for r in rows} == SMOKE_ROWS
    assert (runs / "report.md").exists() and (runs / "report.png").exists()
    # provenance: each row carries the commit dril.py ran at, as its results.json records it
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=runner.ROOT, capture_output=True,
                          text=True).stdout.strip()
    with open(runs / "cells.csv") as f:
        commits = {r["commit"] for r in csv.DictReader(f)}
    assert commits in ({head}, {head + "+dirty"}), (commits, head)
    # killed after one cell: the re-run runs only the other one
    before = cell_returns(runs)
    os.remove(runs / "CartPole-v1" / "dril-n1-s1" / "results.json")
    again = run_script("runner.py", "--grid", "smoke", "--runs", runs, "--workers", 2, "--no-random")
    assert again.returncode == 0
    assert "1 already done, 1 to run" in again.stdout
    assert cell_returns(runs) == before  # and gives the same result again


@pytest.mark.xdist_group("smoke")
def test_smoke_grid_on_a_local_ray_matches_the_process_pool(smoke_local, tmp_path, run_script):
    """--engine ray starts a local Ray (one CPU: the fewest worker processes); each cell is a Ray task,
    with the same results (one of the smoke grid's cells: the engine is the same for one cell as for many)."""
    runs = tmp_path / "ray"
    out = run_script("runner.py", "--env", "CartPole-v1", "--num-trajs", "1", "--seeds", "0", "--methods", "dril",
                     "--runs", runs, "--workers", 1, "--no-random", "--engine", "ray", "--",
                     *runner.GRIDS["smoke"]["flags"])
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "1 cells, 0 already done, 1 to run" in out.stdout
    assert {(r["env"], r["num_trajs"], r["method"]) for r in read_report(runs)} == {r[:3] for r in SMOKE_ROWS}
    assert cell_returns(runs) == {"dril-n1-s0": cell_returns(smoke_local[0])["dril-n1-s0"]}


def test_failing_cell_is_reported_and_the_rest_complete(tmp_path, run_script):
    runs = tmp_path / "mixed"  # BC cells: what a sweep does with a failure does not depend on the method
    flags = runner.GRIDS["smoke"]["flags"]
    out = run_script("runner.py", "--env", "CartPole-v1,NoSuchEnv-v0", "--num-trajs", "1", "--seeds", "0",
                     "--methods", "bc", "--runs", runs, "--workers", 2, "--no-random", "--", *flags)
    assert out.returncode == 1
    assert "1 cell(s) failed" in out.stdout
    assert os.path.join("NoSuchEnv-v0", "bc-n1-s0", "log.txt") in out.stdout
    assert (runs / "CartPole-v1" / "bc-n1-s0" / "results.json").exists()
    assert "expected a registered gymnasium id" in (runs / "NoSuchEnv-v0" / "bc-n1-s0" / "log.txt").read_text()


def test_a_cell_with_a_checkpoint_continues_from_it_and_its_log_goes_on(tmp_path):
    cell = runner.cells_of(["CartPole-v1"], [1], [0], ["dril"], ["--total-steps", "512"])[0]
    out = tmp_path / cell["name"]
    assert "--resume" not in runner.cell_command(cell, str(tmp_path))
    out.mkdir(parents=True)
    (out / "log.txt").write_text("the killed run's lines\n")
    (out / "checkpoint.pt").write_text("not a checkpoint")
    assert runner.cell_command(cell, str(tmp_path))[-2:] == ["--resume", str(out)]  # its own flags, not the grid's
    _, ok, _, log = runner.run_cell(cell, str(tmp_path))
    assert not ok
    lines = open(log).read().splitlines()
    assert lines[0] == "the killed run's lines" and "checkpoint.pt is unreadable" in lines[-1]


def test_paper_grids_have_the_papers_size():
    atari = runner.cells_of(**{k: v for k, v in runner.GRIDS["paper-atari"].items()})
    assert len(atari) == 6 * 6 * 4 * 2
    steps, hours = runner.estimate(atari)
    assert steps == 6 * 6 * 4 * 20_000_000  # BC cells run no RL
    assert hours == pytest.approx(steps / runner.MEASURED_STEPS_PER_SECOND["atari"] / 3600)
    continuous = runner.cells_of(**runner.GRIDS["paper-continuous"])
    steps, hours = runner.estimate(continuous)
    assert steps == 6 * 6 * 4 * 20_000_000  # the authors' budget
    rate = runner.MEASURED_STEPS_PER_SECOND  # four PyBullet tasks, the continuous lander and Hardcore
    assert hours == pytest.approx(steps / 6 * (4 / rate["pybullet"] + 2 / rate["vector"]) / 3600)


def test_minatar_grids_and_their_variants():
    """Figure 3a's grid on the five MinAtar games (a DRIL cell reports BC too), and Table 4's: each
    ablation its own cell and name, its variant read back from the run's flags."""
    grid = runner.cells_of(**runner.GRIDS["minatar"])
    assert len(grid) == 5 * 3 * 3 and {c["method"] for c in grid} == {"dril"}
    table4 = runner.cells_of(**runner.GRIDS["minatar-table4"])
    assert len(table4) == 2 * 3 * 3 and len({c["name"] for c in table4}) == len(table4)
    dropout = next(c for c in table4 if c["name"] == "MinAtar_Breakout-v1/dril-dropout-n3-s1")
    assert dropout["flags"] == ["--uncertainty", "dropout"] and dropout["seed"] == 1
    assert runner.variant_of({"uncertainty": "ensemble", "cost": "clipped", "bc_updates": 1}) == "default"
    assert runner.variant_of({"uncertainty": "dropout", "cost": "raw", "bc_updates": 1}) == "dropout+raw"
    assert runner.variant_of({"uncertainty": "ensemble", "cost": "clipped", "bc_updates": 0}) == "no-bc"
    assert runner.variant_of({"family": "minatar", "lr": 2.5e-4, "cost": "raw"}) == "raw+lr-0.00025"
    bundled = {"env": "MinAtar/SpaceInvaders-v1", "family": "minatar"}
    assert runner.variant_of({**bundled, "demos": "/repo/demos/MinAtar_SpaceInvaders-v1.npz"}) == "default"
    assert runner.variant_of({**bundled, "demos": "/runs/si-sampled.npz"}) == "demos-si-sampled"
    assert runner.variant_of({**bundled, "demos": "/repo/demos/MinAtar_SpaceInvaders-v1-deterministic.npz"}) == \
        "demos-deterministic"  # the env's own name left out: the same variant on every game
    assert runner.bc_variant({**bundled, "demos": "/runs/si-sampled.npz"}) == "demos-si-sampled"  # BC's
    assert runner.bc_variant({**bundled, "bc_lr": 1e-3, "bc_validation": 0.0, "bc_batch_size": 100}) == \
        "bc-lr-0.001+bc-validation-0"  # the recipe's flags that differ from MinAtar's defaults
    assert runner.variant_of({**bundled, "quantile": 0.8, "bc_updates": 1, "bc_epochs": 200}) == \
        "quantile-0.8+bc-updates-1+bc-epochs-200"
    assert runner.variant_of({**bundled, "quantile": 0.9, "bc_updates": 5, "bc_lr": 2.5e-4}) == "default"
    assert runner.bc_variant_of("no-bc+demos-deterministic+quantile-0.98+bc-updates-1+bc-lr-0.001") == \
        "demos-deterministic+bc-lr-0.001"  # the BC that a DRIL variant starts from
    assert runner.bc_variant_of("dropout+quantile-0.98") == "default"
    all_of_d = {**bundled, "bc_recipe": "all-of-d", "bc_lr": 1e-3, "bc_batch_size": 32, "bc_validation": 0.0}
    assert runner.variant_of({**all_of_d, "bc_epochs": 200}) == "bc-recipe-all-of-d"  # the recipe's own values
    assert runner.bc_variant({**all_of_d, "bc_epochs": 50}) == "bc-recipe-all-of-d+bc-epochs-50"  # and one of its own
    assert runner.bc_variant_of("quantile-0.98+bc-recipe-all-of-d") == "bc-recipe-all-of-d"
    assert runner.variant_of({"family": "minatar", "lr": 2.5e-4}) == "lr-0.00025"
    assert runner.variant_of({"family": "minatar", "lr": 2.5e-3}) == "default"
    assert runner.variant_of({"family": "atari", "variance_of": "logits"}) == "variance-of-logits"
    assert runner.variant_of({"family": "minatar", "variance_of": "log-probs"}) == "default"  # MinAtar's own
    import dril
    search = runner.GRIDS["minatar-search"]  # Appendix C.1: each setting named from its own run's flags
    names = {runner.variant_of(vars(dril.parse_args(["--env", search["envs"][0], *search["flags"], *flags])))
             for flags in search["variants"].values()}
    assert len(names) == 9 and "quantile-0.98+bc-updates-1" in names  # the log-probabilities at lr 2.5e-3
    assert "variance-of-probs+lr-0.025+quantile-0.98+bc-updates-1" in names
    second = runner.GRIDS["minatar-search-2"]  # and its second stage
    names = {runner.variant_of(vars(dril.parse_args(["--env", second["envs"][0], *second["flags"], *flags])))
             for flags in second["variants"].values()}
    assert len(names) == 8 and {"quantile-0.8", "default"} <= names  # q 0.9 x 5 steps: the search's choice


def test_interval_statistics_follow_rliables_definitions():
    """IQM: the mean of the middle half (scipy's trim_mean at 0.25, as rliable); probability of
    improvement: P(X > Y) + P(X = Y) / 2 over seed pairs, averaged over envs."""
    assert runner.iqm(np.array([1.0, 2.0, 3.0, 4.0, 100.0])) == 3.0
    assert runner.iqm(np.array([0.0, 10.0, 20.0, 30.0])) == 15.0
    low, high = runner.iqm_interval(np.array([1.0, 2.0, 3.0, 4.0, 100.0]))
    assert low <= 3.0 <= high and runner.iqm_interval(np.array([5.0])) == (5.0, 5.0)
    better, tied = (np.array([2.0, 3.0]), np.array([1.0, 1.0])), (np.array([1.0]), np.array([1.0]))
    assert runner.probability_of_improvement([better, tied]) == 0.75
    groups = {("A", 1, "dril"): [2.0, 3.0, 4.0], ("A", 1, "bc"): [1.0, 1.5, 0.5],
              ("B", 1, "dril"): [1.0, 2.0, 3.0], ("B", 1, "bc"): [1.0, 2.0, 3.0], ("B", 3, "dril"): [1.0]}
    (row,) = runner.improvement_rows(groups, [("dril", "bc")])  # N = 3 has no BC: no row
    assert row["num_trajs"] == 1 and row["envs"] == 2 and row["probability"] == (1.0 + 0.5) / 2
    assert row["low"] <= row["probability"] <= row["high"] <= 1.0


def test_report_compares_each_dril_variant_with_the_bc_it_starts_from(tmp_path):
    """A DRIL variant on other demonstrations is compared with BC on those demonstrations, not with
    the default BC: two envs where DRIL beats its own BC on every seed and loses to the default's."""
    header = "env,num_trajs,seed,method,variant,return,expert,total_steps,ensemble_epochs,commit,date\n"
    rows = [(m, v, r) for m, v, r in [("bc", "default", 5.0), ("dril", "default", 6.0), ("bc", "demos-det", 1.0),
                                      ("dril", "demos-det+quantile-0.98", 2.0)]]
    cells = tmp_path / "cells.csv"
    cells.write_text(header + "".join(f"{e},3,{s},{m},{v},{r + s},10.0,1000,3,abc1234,2026-12-23\n"
                                      for e in "AB" for s in (0, 1) for m, v, r in rows))
    runner.report(str(cells), str(tmp_path / "out"), with_random=False)
    report = (tmp_path / "out" / "report.md").read_text()
    assert "| 3 | 2 | 0.88 [" in report  # the default DRIL over the default BC: 7 of 8 seed pairs, one tie
    assert "| 3, (demos-det+quantile-0.98) | 2 | 0.88 [" in report  # over BC on demos-det, not the default's


def test_the_expert_normalised_score_is_averaged_over_envs_with_a_measured_random_policy():
    """(mean - random) / (expert - random) per row, averaged over envs per N and method; an env whose
    random return was not measured (nan) is left out."""
    row = lambda env, n, method, mean, expert, random: {"env": env, "num_trajs": n, "method": method,
                                                          "mean": mean, "expert": expert, "random": random}
    rows = [row("A", 1, "dril", 6.0, 10.0, 2.0), row("B", 1, "dril", 1.0, 4.0, 0.0),
            row("C", 1, "dril", 9.0, 9.0, float("nan")), row("A", 1, "bc", 2.0, 10.0, 2.0),
            row("A", 3, "bc", 12.0, 10.0, 2.0)]
    scores = {(r["num_trajs"], r["method"]): (r["envs"], r["score"]) for r in runner.normalised_scores(rows)}
    assert scores == {(1, "dril"): (2, (0.5 + 0.25) / 2), (1, "bc"): (1, 0.0), (3, "bc"): (1, 1.25)}


def test_bad_sweep_input(run_script):
    out = run_script("runner.py", "--env", "CartPole-v1", "--methods", "dril,gail")
    assert out.returncode != 0 and "unknown ['gail']" in out.stderr and "Traceback" not in out.stderr
    out = run_script("runner.py")
    assert out.returncode != 0 and "--grid" in out.stderr


def test_report_puts_a_peer_library_beside_bc_and_dril(tmp_path):
    """bench/peer_imitation.py writes dril.py's results.json layout under its own method name."""
    def cell(name, seed, **returns):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps({
            "env_id": "CartPole-v1", "num_trajs": 3, "seed": seed,
            "returns": {"expert": {"mean": 500.0}, **{m: {"mean": v} for m, v in returns.items()}}}))
    cell("dril-n3-s0", 0, bc=100.0, dril=300.0)
    cell("imitation-bc-n3-s0", 0, **{"imitation-bc": 200.0})
    cell("imitation-bc-n3-s1", 1, **{"imitation-bc": 400.0})
    rows = {r["method"]: r for r in runner.report(str(tmp_path), with_random=False)}
    assert set(rows) == {"bc", "dril", "imitation-bc"}
    assert rows["imitation-bc"]["seeds"] == 2 and rows["imitation-bc"]["mean"] == 300.0
    assert rows["imitation-bc"]["std"] == 100.0 and rows["dril"]["expert"] == 500.0
    assert "| CartPole-v1 | 3 | imitation-bc | 2 | 300.0 [200.0, 400.0] | 300.0 ± 100.0 |" in (tmp_path / "report.md").read_text()


def test_suite_table_pairs_each_seed_and_states_the_gap_closed(tmp_path):
    """bench/suite_table.py: per-seed BC -> DRIL pairs and (DRIL - BC) / (expert - BC) over seeds."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("suite_table", os.path.join(runner.ROOT, "bench", "suite_table.py"))
    suite_table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(suite_table)
    for seed, bc, dril in [(0, 100.0, 300.0), (1, 200.0, 400.0)]:
        folder = tmp_path / "CartPole-v1" / f"dril-n3-s{seed}"
        folder.mkdir(parents=True)
        (folder / "results.json").write_text(json.dumps({
            "env_id": "CartPole-v1", "num_trajs": 3, "seed": seed, "total_steps": 512,
            "returns": {"expert": {"mean": 500.0}, "bc": {"mean": bc}, "dril": {"mean": dril}}}))
    runner.report(str(tmp_path), with_random=False)
    row = suite_table.table(str(tmp_path)).splitlines()[-1]
    # BC 150 +- 50, DRIL 350 +- 50: DRIL closes 200 of the 350 between BC and the expert, 57%.
    # no peer in the folder: no peer column
    assert row.startswith("| CartPole-v1 | 3 | 2 | 150.0 ± 50.0 | 350.0 ± 50.0 | +200.0 | 57% | 100 → 300, 200 → 400 | 500.0 |")
    (tmp_path / "CartPole-v1" / "imitation-bc-n3-s0").mkdir()
    (tmp_path / "CartPole-v1" / "imitation-bc-n3-s0" / "results.json").write_text(json.dumps({
        "env_id": "CartPole-v1", "num_trajs": 3, "seed": 0,
        "returns": {"expert": {"mean": 500.0}, "imitation-bc": {"mean": 250.0}}}))
    runner.report(str(tmp_path), with_random=False)
    header, _, row = suite_table.table(str(tmp_path)).splitlines()
    assert "| imitation BC (3 seeds) |" in header and "| 100 → 300, 200 → 400 | 250.0 ± 0.0 | 500.0 |" in row
    # returns under 100 (Atari's) pair to one decimal
    (tmp_path / "Pong").mkdir()
    for seed, bc, dril in [(0, -15.7, -21.0), (1, -21.0, -20.6)]:
        folder = tmp_path / "Pong" / "PongNoFrameskip-v4" / f"dril-n3-s{seed}"
        folder.mkdir(parents=True)
        (folder / "results.json").write_text(json.dumps({
            "env_id": "PongNoFrameskip-v4", "num_trajs": 3, "seed": seed,
            "returns": {"expert": {"mean": 21.0}, "bc": {"mean": bc}, "dril": {"mean": dril}}}))
    runner.report(str(tmp_path / "Pong"), with_random=False)
    assert "| −15.7 → −21.0, −21.0 → −20.6 | 21.0 |" in suite_table.table(str(tmp_path / "Pong"))
    # a value that rounds to zero prints without a minus sign; a negative one with a typographic minus
    assert [suite_table.number(x, spec) for x, spec in [(-0.2, ".0f"), (-0.04, "+.1f"), (-2.1, ".1f")]] == ["0", "+0.0", "−2.1"]


def test_disagreement_probe_scores_both_continuous_costs_each_with_its_own_quantile(tmp_path, run_script):
    """bench/ensemble_disagreement.py on Box actions: q is each cost's 90th percentile on D, so
    at least 90% of D earns +1 under each, and the clamped actions' mean |a| is reported."""
    out = run_script("bench/ensemble_disagreement.py", "--env", "LunarLanderContinuous-v3", "--num-trajs", 1,
                     "--epochs", 1, "--frames", 16, "--out", tmp_path)
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "disagreement.json").read_text())
    row = report["rows"][-1]
    assert report["discrete"] is False and set(row["quantile_threshold"]) == {"projected", "trace"}
    assert set(row["sets"]) == {f"{s}, {k}" for s in ("demos", "heldout", "random") for k in ("projected", "trace")}
    for kind in ("projected", "trace"):
        assert row["sets"][f"demos, {kind}"]["plus_one_share"] >= 0.9 - 1e-6  # float32 share
        assert 0 <= row["sets"][f"random, {kind}"]["mean_abs_action"] <= 1  # clamped to the lander's [-1, 1]
    assert (tmp_path / "disagreement.png").exists()


def test_report_reads_back_its_cells_csv_and_a_later_source_replaces_a_cell(tmp_path):
    """cells.csv, one row per cell and method, rebuilds the same report without the run folders,
    joined with new cells; a cell in a later source replaces the same (env, N, seed, method, budget)."""
    runs = tmp_path / "runs"
    for seed, bc, dril in [(0, 100.0, 300.0), (1, 200.0, 500.0)]:
        (runs / f"dril-n3-s{seed}").mkdir(parents=True)
        (runs / f"dril-n3-s{seed}" / "results.json").write_text(json.dumps({
            "env_id": "CartPole-v1", "num_trajs": 3, "seed": seed, "total_steps": 512,
            "returns": {"expert": {"mean": 500.0}, "bc": {"mean": bc}, "dril": {"mean": dril}}}))
    before = runner.report(str(runs), with_random=False)
    with open(runs / "cells.csv") as f:
        cells = list(csv.DictReader(f))
    assert [(c["seed"], c["method"], float(c["return"])) for c in cells] == \
        [("0", "bc", 100.0), ("0", "dril", 300.0), ("1", "bc", 200.0), ("1", "dril", 500.0)]
    again = runner.report([str(runs / "cells.csv")], str(tmp_path / "again"), with_random=False)
    drop_random = lambda rows: [{k: v for k, v in r.items() if k != "random"} for r in rows]  # nan != nan
    assert drop_random(again) == drop_random(before)
    # a newer run of seed 1's DRIL cell, as a CSV after the old one
    newer = tmp_path / "newer.csv"
    header = "env,num_trajs,seed,method,variant,return,expert,total_steps,ensemble_epochs,commit,date\n"
    newer.write_text(header + "CartPole-v1,3,1,dril,default,400.0,500.0,512,3,abc1234,2026-12-18\n")
    rows = {r["method"]: r for r in runner.report([str(runs / "cells.csv"), str(newer)], str(tmp_path / "m"),
                                                 with_random=False)}
    assert rows["dril"]["mean"] == 350.0 and rows["dril"]["seeds"] == 2 and rows["bc"]["mean"] == 150.0
    # bad sources: one line naming the value and what was expected
    newer.write_text("env,num_trajs,seed,method,return\nCartPole-v1,3,1,dril,400.0\n")
    report = lambda *args: lambda: runner.main(["--report", *map(str, args), "--no-random"])
    assert_refused(report(newer, "--report-out", tmp_path / "x"), "missing column(s) ['variant', 'expert', 'total_steps'")
    assert not (tmp_path / "x").exists()
    newer.write_text(header + "CartPole-v1,three,1,dril,default,400.0,500.0,512,3,abc1234,2026-12-18\n")
    assert_refused(report(newer, "--report-out", tmp_path / "x"), "line 2: num_trajs 'three', expected an integer")
    assert_refused(report(runs / "cells.csv"), "needs --report-out")
    assert_refused(report(tmp_path / "nothing.txt"), "expected a sweep folder or a cells .csv file")


def test_report_keeps_each_budget_of_a_cell_apart(tmp_path):
    """Cells that differ only in total_steps are two cells: a method the report holds at more than
    one budget carries the budget in its label, and DRIL is compared with BC of the same budget."""
    header = "env,num_trajs,seed,method,variant,return,expert,total_steps,ensemble_epochs,commit,date\n"
    rows = [("A", 0, "bc", 1.0, 1000000), ("A", 0, "dril", 0.5, 1000000), ("A", 1, "bc", 2.0, 1000000),
            ("A", 1, "dril", 3.0, 1000000), ("A", 0, "bc", 1.5, 3000000), ("A", 0, "dril", 9.0, 3000000)]
    cells = tmp_path / "cells.csv"
    cells.write_text(header + "".join(f"{e},3,{s},{m},default,{r},10.0,{t},40,abc1234,2026-12-19\n"
                                      for e, s, m, r, t in rows))
    by_method = {r["method"]: r for r in runner.report(str(cells), str(tmp_path / "out"), with_random=False)}
    assert sorted(by_method) == ["bc, 1M steps", "bc, 3M steps", "dril, 1M steps", "dril, 3M steps"]
    assert by_method["dril, 1M steps"]["seeds"] == 2 and by_method["dril, 3M steps"]["mean"] == 9.0
    report = (tmp_path / "out" / "report.md").read_text()
    assert "| 3, 1M steps | 1 | 0.50 [" in report and "| 3, 3M steps | 1 | 1.00 [" in report
    with open(tmp_path / "out" / "cells.csv") as f:
        assert len(list(csv.DictReader(f))) == 6
    one_budget = tmp_path / "one.csv"
    one_budget.write_text(header + "A,3,0,bc,default,1.0,10.0,512,3,abc1234,2026-12-19\n"
                          "A,3,0,peer-bc,default,2.0,10.0,0,0,abc1234,2026-12-19\n")  # each method at one budget
    rows = runner.report(str(one_budget), str(tmp_path / "one"), with_random=False)
    assert [r["method"] for r in rows] == ["bc", "peer-bc"]


def test_report_plot_draws_the_random_line_only_where_it_was_measured(tmp_path, monkeypatch):
    """With --no-random the random column is nan: the plot has no random line or legend entry.  The
    figure has one legend, under its panels, naming each line once."""
    import matplotlib.pyplot as plt
    figures, close = [], plt.close
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figures plot_report closes
    row = {"env": "CartPole-v1", "num_trajs": 1, "method": "dril", "seeds": 1, "median": 100.0, "mean": 100.0, "std": 0.0,
           "min": 100.0, "max": 100.0, "expert": 500.0}
    for name, random in [("measured", 9.5), ("skipped", float("nan"))]:
        runner.plot_report([dict(row, random=random)], str(tmp_path / f"{name}.png"))
        assert (tmp_path / f"{name}.png").exists()
    legends = [[t.get_text() for t in fig.legends[0].get_texts()] for fig in figures]
    assert legends == [["DRIL", "expert", "random"], ["DRIL", "expert"]]
    assert [len(fig.axes[0].lines) for fig in figures] == [3, 2]  # the DRIL line, expert, random
    for fig in figures:
        close(fig)


def test_atari_reduced_script_passes_its_cells_flags_and_threads_and_names_bad_input(tmp_path):
    """bench/atari_reduced.sh through bench/cells.sh: Breakout's cells get the 40,000-frame cut and
    CELL_THREADS threads, STEPS, CHECKPOINT_EVERY and ENSEMBLE_EPOCHS reach dril.py, a stopped cell
    continues from its checkpoint; an unknown game or a bad count is a one-line error with exit 2."""
    import subprocess
    fake = tmp_path / "fake_dril.sh"  # stands in for `python dril.py`: prints what it was given
    fake.write_text('#!/bin/sh\necho "threads=$OMP_NUM_THREADS args=$*"\n'  # FAKE_STOP: as dril.py on SIGTERM
                    '[ -n "$FAKE_STOP" ] && { echo "interrupted at env step 8; checkpoint saved: resume with" >&2; exit 1; }\n'
                    '[ -z "$FAKE_CRASH" ]\n')
    fake.chmod(0o755)
    script = os.path.join(runner.ROOT, "bench", "atari_reduced.sh")

    def run(**env):
        return subprocess.run(["bash", script, str(tmp_path / "runs"), "1"], capture_output=True, text=True,
                              env={**os.environ, "CELL_COMMAND": str(fake), "SEEDS": "2", **env}, timeout=60)
    out = run(GAME="BreakoutNoFrameskip-v4", CELL_THREADS="2", CELL_JOBS="1")
    assert out.returncode == 0, out.stderr
    log = (tmp_path / "runs" / "BreakoutNoFrameskip-v4" / "dril-n1-s2.log").read_text()
    assert log.startswith("threads=2 args=--env BreakoutNoFrameskip-v4 --method dril --num-trajs 1 --seed 2 ")
    assert "--total-steps 1000000 --max-episode-steps 40000 --out " in log
    assert "--ensemble-epochs 40 --total-steps" in log
    out = run(STEPS="3000000", CHECKPOINT_EVERY="200000", ENSEMBLE_EPOCHS="100")
    log = (tmp_path / "runs" / "PongNoFrameskip-v4" / "dril-n1-s2.log").read_text()
    assert "--ensemble-epochs 100 --total-steps 3000000 --checkpoint-every 200000 --out " in log, log
    stopped = tmp_path / "runs" / "BreakoutNoFrameskip-v4" / "dril-n1-s2"
    stopped.mkdir()
    (stopped / "checkpoint.pt").write_text("")  # as a cell stopped by SIGTERM leaves it
    out = run(GAME="BreakoutNoFrameskip-v4")
    assert out.returncode == 0 and "resume BreakoutNoFrameskip-v4/dril-n1-s2" in out.stdout, out.stdout
    log = (tmp_path / "runs" / "BreakoutNoFrameskip-v4" / "dril-n1-s2.log").read_text().splitlines()
    assert len(log) == 2 and log[1] == f"threads=1 args=--resume {stopped}"
    out = run(GAME="BreakoutNoFrameskip-v4", FAKE_STOP="1")  # stopped again: said so, not FAILED
    assert "stopped BreakoutNoFrameskip-v4/dril-n1-s2 at a checkpoint" in out.stdout and "FAILED" not in out.stdout
    out = run(GAME="BreakoutNoFrameskip-v4", FAKE_CRASH="1")  # any other non-zero exit is FAILED
    assert "FAILED BreakoutNoFrameskip-v4/dril-n1-s2" in out.stdout, out.stdout
    for env, message in [({"GAME": "QbertNoFrameskip-v4"}, "GAME: 'QbertNoFrameskip-v4' has no reduced-budget cells"),
                         ({"CELL_THREADS": "0"}, "CELL_THREADS: '0' is not a count (expected a positive integer)"),
                         ({"SEEDS": "x"}, "SEEDS: 'x' is not a seed"),
                         ({"STEPS": "3M"}, "STEPS: '3M' is not a step count"),
                         ({"ENSEMBLE_EPOCHS": "0"}, "ENSEMBLE_EPOCHS: '0' is not an epoch count")]:
        out = run(**env)
        assert out.returncode == 2 and out.stderr.count("\n") == 1 and message in out.stderr, out.stderr


def test_summarise_tables_each_variant_with_its_seeds_pairs_and_plots_the_curves(tmp_path, run_script):
    """bench/summarise.py: a row per (variant, N) with mean +- std over seeds and each seed's BC -> DRIL."""
    for seed, bc, dril in [(0, 100.0, 300.0), (1, 200.0, 400.0)]:
        folder = tmp_path / "runs" / f"dril-n1-s{seed}"
        folder.mkdir(parents=True)
        (folder / "results.json").write_text(json.dumps({
            "env_id": "CartPole-v1", "num_trajs": 1, "seed": seed,
            "returns": {"expert": {"mean": 500.0, "std": 0.0, "episodes": 20}, "bc": {"mean": bc, "episodes": 10},
                        "dril": {"mean": dril, "episodes": 10}}}))
        (folder / "metrics.csv").write_text("env_steps,episode_return,eval_return,positive_reward_share\n"
                                            "100,20.0,nan,0.9\n200,nan,150.0,0.8\n")
    out = run_script("bench/summarise.py", tmp_path / "runs", "--prefix", tmp_path / "cartpole")
    assert out.returncode == 0, out.stderr
    table = (tmp_path / "cartpole.md").read_text()
    assert "| dril | 1 | 2 | 150.0 ± 50.0 | 350.0 ± 50.0 | +200.0 | 100 → 300, 200 → 400 |" in table
    assert (tmp_path / "cartpole_curves.png").stat().st_size > 0


@pytest.mark.parametrize("study", sorted(d for d in os.listdir(os.path.join(runner.ROOT, "results"))
                                         if os.path.exists(os.path.join(runner.ROOT, "results", d, "report.md"))))
def test_the_committed_report_is_rebuilt_from_its_cells_csv(tmp_path, study):
    """Every results/<study>/report.md is what `runner.py --report results/<study>/cells.csv` makes
    (the random column and the normalised score aside: they need the random policy, measured when
    the report is made)."""
    folder = os.path.join(runner.ROOT, "results", study)
    runner.report(os.path.join(folder, "cells.csv"), str(tmp_path), with_random=False)
    random_column = lambda line: line.count("|") == 10  # the per-cell table's rows end in "| random |"
    before_score = lambda text: text.split("\n\nMean expert-normalised score")[0]  # the report's last table
    drop_random = lambda path: [line.rsplit("|", 2)[0] if random_column(line) else line
                                for line in before_score(open(path).read()).splitlines()]
    assert drop_random(tmp_path / "report.md") == drop_random(os.path.join(folder, "report.md"))


def markdown_rows(text, header):
    """The rows of the Markdown table under `header` (its first line), as lists of stripped cells."""
    lines = text.splitlines()
    start = lines.index(header) + 2
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip().replace("**", "").replace("−", "-") for cell in line.strip("|").split("|")])
    return rows


WIDE = " | ".join(f"{m}, N = {{{i}}}" for i in range(3) for m in ("BC", "DRIL"))
PEERS = {"BC": "bc", "DRIL": "dril", "BC, paper's recipe": "bc (bc-recipe-paper)",
         "DRIL, paper's recipe": "dril (bc-recipe-paper)"}  # the peers table's columns: the report's methods


@pytest.mark.parametrize("study, header, column, env_of, variant", [
    ("minatar", "| game | " + WIDE.format(1, 3, 10) + " | expert | random |", "return: median [min, max]",
     "MinAtar/{}-v1".format, ""),
    ("atari", "| game | " + " | ".join(f"{m}, N = {n}, {b}" for n, b in [(1, "1M"), (3, "1M"), (3, "3M")]
                                       for m in ("BC", "DRIL")) + " | expert | random |",
     "return: median [min, max]", "{}NoFrameskip-v4".format, ""),
    ("continuous", "| env | " + WIDE.format(1, 3, 5) + " | expert | random |", "mean ± std", str, "bc-recipe-paper"),
    ("lunarlander", "| env | N | " + " | ".join(PEERS) + " | imitation BC | imitation GAIL |", "mean ± std", None, ""),
])
def test_results_page_tables_are_the_committed_reports(study, header, column, env_of, variant):
    """The BC and DRIL numbers of RESULTS.md's tables are those of results/<study>/report.md: one row
    per env with columns "BC, N = n" ("BC, N = n, 3M" where the report holds more than one budget;
    "—" where it holds no such cell) of the report's `variant`, or, for LunarLander in the peers table,
    one row per N with PEERS' columns."""
    report = open(os.path.join(runner.ROOT, "results", study, "report.md")).read()
    header_line = report.splitlines()[0]
    names = [cell.strip() for cell in header_line.strip("|").split("|")]
    by_cell = {(r[0], r[1], r[2]): r[names.index(column)] for r in markdown_rows(report, header_line)}
    page = open(os.path.join(runner.ROOT, "RESULTS.md")).read()
    wide = env_of is not None
    columns = [cell.strip() for cell in header.strip("|").split("|")]
    checked = 0
    for row in markdown_rows(page, header):
        if not wide and row[0] != "LunarLander-v3":
            continue
        for name, value in zip(columns[1:], row[1:]):
            if wide and name.startswith(("BC, N = ", "DRIL, N = ")):
                method, _, n = name.partition(", N = ")
                n, _, budget = n.partition(", ")
                label = method.lower() + (f" ({variant})" if variant else "") + (f", {budget} steps" if budget else "")
                cell = (env_of(row[0]), n, label)
            elif not wide and name in PEERS:
                cell = (row[0], row[1], PEERS[name])
            else:
                continue
            assert value == by_cell.get(cell, "—"), (study, cell)
            checked += value != "—"
    assert checked >= 6
