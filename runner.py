"""The experiment runner around dril.py: grids of runs (env x demonstrations x seed x method), locally or on a
Ray cluster, aggregated into the paper's tables and plots; demonstrations from other layouts; TensorBoard logs.

    python runner.py --grid smoke                                  # two tiny CartPole cells
    python runner.py --env LunarLander-v3 --num-trajs 1,3,5 --seeds 0,1,2 --methods dril
    python runner.py --grid paper-continuous --engine ray --address auto   # an existing Ray cluster
    python runner.py --report runs/sweep-smoke                     # tables and plots from finished runs
    python runner.py --report results/continuous/cells.csv runs/new --report-out runs/merged   # old and new
    python runner.py --import-demos minari:D4RL/door/human-v2 --out demos/AdroitHandDoor-v1.npz
    python runner.py --tensorboard runs/LunarLander-v3-dril-n3-s0  # its metrics.csv as TensorBoard events

Every cell is one `python dril.py ... --out RUNS/<env>/<method>-n<N>-s<seed>` process with its own
log.  A cell whose results.json exists is skipped, and one with a checkpoint.pt (a killed or
preempted run) continues from it with `dril.py --resume`, so a killed sweep re-run finishes only what is
missing.  Flags after `--` go to every cell (e.g. `-- --total-steps 200000`).  The report (median
and min/max over seeds, the paper's protocol, and mean +- std) also writes cells.csv, one row per
cell and method, which --report reads back: commit it, and a table or plot can be rebuilt, and
joined with new cells, after the run folders are gone.  Cells of different budgets (--total-steps)
are different cells: where a report holds a method at more than one, its labels name the budget.
The probability of improvement compares each DRIL label with the BC it starts from (the same
demonstrations, BC recipe and budget); the expert-normalised score, (return - random) / (expert -
random), is averaged over the envs per N.
"""
import argparse
import csv
import glob
import json
import math
import os
import pathlib
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed

ROOT = os.path.dirname(os.path.abspath(__file__))

# The paper's grids (Figures 3a and 4) and a smoke test.  Steps per second were measured with
# dril.py on the development machine (RESULTS.md); envs without a measurement use the closest one.
MINATAR_GAMES = ["Breakout", "SpaceInvaders", "Asterix", "Freeway", "Seaquest"]
GRIDS = {
    "smoke": dict(envs=["CartPole-v1"], num_trajs=[1], seeds=[0, 1], methods=["dril"],
                  flags=["--total-steps", "512", "--num-envs", "2", "--num-steps", "64", "--ensemble-epochs", "3",
                         "--bc-epochs", "3", "--eval-episodes", "2", "--ppo-epochs", "2", "--num-minibatches", "2",
                         "--max-episode-steps", "100"]),
    "paper-atari": dict(envs=["BeamRiderNoFrameskip-v4", "BreakoutNoFrameskip-v4", "PongNoFrameskip-v4",
                              "QbertNoFrameskip-v4", "SeaquestNoFrameskip-v4", "SpaceInvadersNoFrameskip-v4"],
                        num_trajs=[1, 3, 5, 10, 15, 20], seeds=[0, 1, 2, 3], methods=["bc", "dril"],
                        flags=["--total-steps", "20000000"]),
    # Figure 3a's protocol on the five MinAtar games at the MinAtar family's defaults; a DRIL cell also
    # reports the BC policy it starts from
    "minatar": dict(envs=[f"MinAtar/{game}-v1" for game in MINATAR_GAMES], num_trajs=[1, 3, 10],
                    seeds=[0, 1, 2], methods=["dril"], flags=[]),
    # Table 4's ablations on MinAtar: each cell's variant is read from its results.json (variant_of)
    "minatar-table4": dict(envs=["MinAtar/Breakout-v1", "MinAtar/SpaceInvaders-v1"], num_trajs=[3],
                           seeds=[0, 1, 2], methods=["dril"], flags=[],
                           variants={"dropout": ["--uncertainty", "dropout"], "raw": ["--cost", "raw"],
                                     "no-bc": ["--bc-updates", "0"]}),
    # Appendix C.1's search on Space Invaders, N = 3 (its choice is the MinAtar family's defaults): Table 1's
    # policy learning rates x the cost forms (the paper's probabilities, the authors' logits, the log-probabilities)
    # at the paper's q and one BC update per policy-gradient update (its rows with one threshold per action ran
    # at commit 3ccbe59, RESULTS.md)
    "minatar-search": dict(envs=["MinAtar/SpaceInvaders-v1"], num_trajs=[3], seeds=[0, 1, 2], methods=["dril"],
                           flags=["--quantile", "0.98", "--bc-updates", "1"],
                           variants={f"{form}-lr{lr:g}": [*flags, "--lr", str(lr)]
                                     for form, flags in [("probs", ["--variance-of", "probs"]),
                                                         ("logits", ["--variance-of", "logits"]),
                                                         ("log-probs", ["--variance-of", "log-probs"])]
                                     for lr in (2.5e-2, 2.5e-3, 2.5e-4)}),
    # its second stage at the first stage's best (the log-probabilities' variance, lr 2.5e-3): Table 1's
    # quantiles x BC updates per policy-gradient update, and the same setting from the BC recipe that the BC
    # ablation found strongest (Adam 1e-3, batches of 32, all of D for 200 epochs)
    "minatar-search-2": dict(envs=["MinAtar/SpaceInvaders-v1"], num_trajs=[3], seeds=[0, 1, 2], methods=["dril"],
                             flags=["--variance-of", "log-probs", "--lr", "2.5e-3"],
                             variants={**{f"q{q:g}-bc{updates}": ["--quantile", str(q), "--bc-updates", str(updates)]
                                          for q in (0.8, 0.9, 0.95, 0.98) for updates in (1, 5)
                                          if (q, updates) != (0.98, 1)},  # the first stage's own cell
                                       "bc-all-of-d": ["--quantile", "0.98", "--bc-updates", "1",
                                                       "--bc-recipe", "all-of-d"]}),
    # Appendix C.2's search for the vector family, on LunarLander-v3 N = 3 (the first command's env, the cheapest
    # vector env with room between BC and the expert; its choice is fixed for every vector env): Table 3's policy
    # learning rates and the authors' 3e-4, at Table 3's q and one BC update per policy-gradient update
    "vector-search": dict(envs=["LunarLander-v3"], num_trajs=[3], seeds=[0, 1], methods=["dril"],
                          flags=["--quantile", "0.98", "--bc-updates", "1"],
                          variants={f"lr{lr:g}": ["--lr", str(lr)]
                                    for lr in (2.5e-3, 2.5e-4, 1e-4, 5e-5, 2.5e-5, 3e-4)}),
    # Figure 4's tasks at the authors' budget for continuous control (their code: 20M env steps)
    "paper-continuous": dict(envs=["HalfCheetahBulletEnv-v0", "Walker2DBulletEnv-v0", "HopperBulletEnv-v0",
                                   "AntBulletEnv-v0", "LunarLanderContinuous-v3", "BipedalWalkerHardcore-v3"],
                             num_trajs=[1, 3, 5, 10, 15, 20], seeds=[0, 1, 2, 3], methods=["bc", "dril"],
                             flags=["--total-steps", "20000000"]),
}
# DRIL's env steps per second, one run per core: bench/speed.py on LunarLander-v3 and Pong, and the
# progress lines of the Walker2D suite cells for PyBullet and of a SpaceInvaders cell for MinAtar (RESULTS.md)
MEASURED_STEPS_PER_SECOND = {"vector": 2513.0, "atari": 386.0, "pybullet": 1290.0, "minatar": 5656.0}


def throughput_family(env_id, family):
    return "pybullet" if "BulletEnv" in env_id else family


def fail(message):
    sys.exit(f"runner.py: error: {message}")


def cells_of(envs, num_trajs, seeds, methods, flags, variants=None):
    """Every cell of a grid, seed by seed (a grid stopped early has whole seeds); variants
    {name: flags} adds those flags to cells of their own."""
    return [{"env": e, "num_trajs": n, "seed": s, "method": m, "flags": list(flags) + variant_flags,
             "name": os.path.join(e.replace("/", "_"), f"{m}{'-' + v if v else ''}-n{n}-s{s}")}
            for s in seeds for e in envs for n in num_trajs for m in methods
            for v, variant_flags in (variants or {None: []}).items()]


BC_FLAGS = ["bc_recipe", "bc_lr", "bc_batch_size", "bc_validation", "bc_epochs"]  # BC's recipe, and the members'


def flags_from_defaults(config, keys):
    """FLAG-VALUE for each of keys whose value in a run's config is not its family's default (a BC flag's:
    its --bc-recipe's value)."""
    from dril import BC_RECIPES, FAMILY_DEFAULTS  # torch with it: only once a run's results are read
    defaults = FAMILY_DEFAULTS.get(config.get("family"), {})
    defaults = {**defaults, **BC_RECIPES.get(config.get("bc_recipe", defaults.get("bc_recipe")), {})}
    return [f"{key.replace('_', '-')}-{value:g}" if isinstance(value, (int, float)) else
            f"{key.replace('_', '-')}-{value}"
            for key in keys if (value := config.get(key)) is not None and value != defaults.get(key, value)]


def demos_variant(config):
    """demos-NAME where a run's --demos is not its env's bundled file (demos/<env>.npz); NAME drops the
    env's own name, so that demos/<env>-deterministic.npz is demos-deterministic on every env."""
    stem = os.path.splitext(os.path.basename(config.get("demos") or ""))[0]
    env = config.get("env", "").replace("/", "_")
    return [f"demos-{stem.removeprefix(env + '-')}"] if stem and stem != env else []


def bc_variant_of(variant):
    """The variant of the BC policy that a DRIL variant starts from: its demos-NAME and BC-recipe parts."""
    recipe = tuple(f"{key.replace('_', '-')}-" for key in BC_FLAGS)
    return "+".join(part for part in variant.split("+") if part.startswith(("demos-", *recipe))) or "default"


def bc_variant(config):
    """BC's variant: demos-NAME, its --bc-recipe where it is not its family's and BC's flags where they
    differ from the recipe's (e.g. bc-recipe-all-of-d+bc-epochs-100), joined by +, or default."""
    return "+".join(demos_variant(config) + flags_from_defaults(config, BC_FLAGS)) or "default"


def variant_of(config):
    """A DRIL run's variant, from its own flags: Table 4's dropout, raw and no-bc, demos-NAME, then FLAG-VALUE for --variance-of, --lr, --quantile, --bc-updates and BC's recipe where
    they differ from their family's defaults, joined by +, or default.
    (Rows of removed probes name their variant in cells.csv, with the commit that ran them.)"""
    bc_updates = ["bc_updates"] if config.get("bc_updates") != 0 else []  # 0 is Table 4's no-bc
    parts = [name for name, differs in [("dropout", config.get("uncertainty", "ensemble") != "ensemble"),
                                        ("raw", config.get("cost", "clipped") != "clipped"),
                                        ("no-bc", config.get("bc_updates", 1) == 0)] if differs]
    parts += demos_variant(config)
    parts += [f"greedy-rollout-share-{config['greedy_rollout_share']:g}"] if config.get("greedy_rollout_share") else []
    parts += flags_from_defaults(config, ["variance_of", "lr", "quantile", *bc_updates, *BC_FLAGS])
    return "+".join(parts) or "default"


def cell_command(cell, runs):
    out = os.path.join(runs, cell["name"])
    if os.path.exists(os.path.join(out, "checkpoint.pt")):  # killed mid-run: continue with its own flags
        return [sys.executable, os.path.join(ROOT, "dril.py"), "--resume", out]
    return [sys.executable, os.path.join(ROOT, "dril.py"), "--env", cell["env"], "--method", cell["method"],
            "--num-trajs", str(cell["num_trajs"]), "--seed", str(cell["seed"]),
            "--out", out, *cell["flags"]]


def run_cell(cell, runs):
    """Run one cell as a subprocess; returns (cell, ok, seconds, log path).  Also the Ray task."""
    out = os.path.join(runs, cell["name"])
    os.makedirs(out, exist_ok=True)
    log = os.path.join(out, "log.txt")
    started = time.time()
    command = cell_command(cell, runs)
    with open(log, "a" if "--resume" in command else "w") as f:  # a resumed cell's log goes on
        # one core per cell: without this, every cell's torch spreads over all cores and they contend
        env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
        code = subprocess.call(command, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, env=env)
    return cell, code == 0 and os.path.exists(os.path.join(out, "results.json")), time.time() - started, log


def estimate(cells):
    """Total env steps and CPU hours from dril.py's per-family defaults and measured throughput."""
    import dril
    steps, seconds = 0, 0.0
    for c in cells:
        if c["method"] == "bc":
            continue
        try:
            args = dril.parse_args(["--env", c["env"], *c["flags"]])
        except SystemExit as e:  # a bad cell: counted as a failure when it runs
            print(f"cannot estimate {c['name']}: {e}")
            continue
        steps += args.total_steps
        seconds += args.total_steps / MEASURED_STEPS_PER_SECOND[throughput_family(args.env, args.family)]
    return steps, seconds / 3600


def sweep(cells, runs, engine="local", workers=None, address=None):
    todo = [c for c in cells if not os.path.exists(os.path.join(runs, c["name"], "results.json"))]
    print(f"{len(cells)} cells, {len(cells) - len(todo)} already done, {len(todo)} to run in {runs}", flush=True)
    failures, durations, started = [], [], time.time()
    workers = workers or os.cpu_count() or 1

    def progress(done):
        running = min(workers, len(todo) - done)
        eta = (len(todo) - done) * (sum(durations) / len(durations)) / workers if durations else float("nan")
        print(f"[{time.time() - started:7.0f}s] done {done - len(failures)}/{len(todo)}, running {running}, "
              f"failed {len(failures)}, time left ~{eta / 60:.1f} min", flush=True)

    if engine == "ray":
        try:
            import ray
        except ImportError:
            fail("--engine ray needs Ray: pip install -r requirements-ray.txt")
        ray.init(address=address, num_cpus=None if address else workers, ignore_reinit_error=True,
                 log_to_driver=False)
        task = ray.remote(num_cpus=1)(run_cell)
        pending = [task.remote(c, os.path.abspath(runs)) for c in todo]
        results = []
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            results.append(ray.get(ready[0]))
            record(results[-1], failures, durations)
            progress(len(results))
        ray.shutdown()
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:  # threads that each wait on a process
            futures = [pool.submit(run_cell, c, runs) for c in todo]
            for i, future in enumerate(as_completed(futures), 1):
                record(future.result(), failures, durations)
                progress(i)
    if failures:
        print(f"{len(failures)} cell(s) failed:")
        for cell, log in failures:
            print(f"  {cell['name']}: see {log}")
    return failures


def record(result, failures, durations):
    cell, ok, seconds, log = result
    durations.append(seconds)
    if not ok:
        failures.append((cell, log))


# ------------------------------------------------------------------------------------------------
# Report: mean +- std over seeds per env x N x method, with expert and random; return against N.
# ------------------------------------------------------------------------------------------------


def random_return(env_id, episodes=10):
    import gymnasium as gym
    import dril
    dril.family_of(env_id)  # registers its family's ids
    env = gym.make(env_id)
    env.action_space.seed(0)
    totals = []
    for e in range(episodes):
        env.reset(seed=e)
        total, done = 0.0, False
        while not done:
            _, r, term, trunc, _ = env.step(env.action_space.sample())
            total, done = total + r, term or trunc
        totals.append(total)
    return sum(totals) / len(totals)


# One row per finished cell and method: what report() aggregates, and what it writes as cells.csv so
# that a table or plot can be rebuilt after the run folders are gone (pass the CSV to --report).
# Provenance is the commit and the date: for a run folder, the commit its results.json records (dril.py's
# checkout when the run started) and the day results.json was written.
CELL_FIELDS = ["env", "num_trajs", "seed", "method", "variant", "return", "expert", "total_steps",
               "ensemble_epochs", "commit", "date"]
NUMERIC_FIELDS = [("num_trajs", int), ("seed", int), ("return", float), ("expert", float), ("total_steps", int),
                  ("ensemble_epochs", int)]


def cells_in(source):
    """The cell rows of a sweep folder (every results.json under it) or of a cells CSV."""
    if os.path.isdir(source):
        rows = []
        for path in sorted(glob.glob(os.path.join(source, "**", "results.json"), recursive=True)):
            with open(path) as f:
                r = json.load(f)
            date = time.strftime("%Y-%m-%d", time.gmtime(os.path.getmtime(path)))
            for method, result in r["returns"].items():  # bc, dril, and peers' methods (bench/peer_imitation.py)
                if method != "expert":
                    config = r.get("config", {})
                    variant = variant_of(config) if method == "dril" else bc_variant(config)
                    rows.append({"env": r["env_id"], "num_trajs": r["num_trajs"], "seed": r["seed"], "method": method,
                                 "variant": variant, "return": result["mean"],
                                 "expert": r["returns"]["expert"]["mean"], "total_steps": r.get("total_steps", 0),
                                 "ensemble_epochs": r.get("config", {}).get("ensemble_epochs", 0),
                                 "commit": r.get("commit", "unknown"), "date": date})
        return rows
    if not source.endswith(".csv") or not os.path.isfile(source):
        fail(f"--report {source!r}: expected a sweep folder or a cells .csv file")
    with open(source, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in CELL_FIELDS if c not in (reader.fieldnames or [])]
        if missing:
            fail(f"{source}: missing column(s) {missing}, expected {','.join(CELL_FIELDS)}")
        rows = list(reader)
    for line, row in enumerate(rows, 2):
        for field, kind in NUMERIC_FIELDS:
            try:
                row[field] = kind(row[field])
            except (TypeError, ValueError):
                fail(f"{source}, line {line}: {field} {row[field]!r}, expected {'an integer' if kind is int else 'a number'}")
    return rows


def report(sources, out=None, with_random=True):
    """Aggregate sweep folders and cells CSVs (a later source's cell replaces an earlier one's) into
    OUT/cells.csv, report.csv, report.md and report.png; OUT defaults to the first folder."""
    sources = [sources] if isinstance(sources, str) else list(sources)
    cells = {}  # (env, N, seed, method, variant, steps) -> row.  A DRIL run also reports the BC policy it
    for source in sources:  # starts from, the BC cell of the same seed: keying by seed counts it once
        cells.update({(c["env"], c["num_trajs"], c["seed"], c["method"], c["variant"], c["total_steps"]): c
                      for c in cells_in(source)})
    if not cells:
        fail(f"no results.json or cell rows in {', '.join(sources)}")
    out = out or next((s for s in sources if os.path.isdir(s)), None)
    if out is None:
        fail("--report with only CSV files needs --report-out DIR for the report")
    import numpy as np
    import dril  # torch with it: imported only once the sources are known to be good
    groups, experts = {}, {}  # (env, N, method) -> returns over seeds; a variant other than the default is its own method,
    label = lambda method, variant: method if variant == "default" else f"{method} ({variant})"
    budgets = {}  # and so is each budget of a method that the cells hold at more than one
    for (_, _, _, method, variant, steps) in cells:
        budgets.setdefault(label(method, variant), set()).add(steps)
    name_of = lambda method, variant, steps: label(method, variant) + (
        f", {steps_label(steps)}" if len(budgets.get(label(method, variant), ())) > 1 else "")
    for (env, n, _, method, variant, steps), c in sorted(cells.items()):
        name = name_of(method, variant, steps)
        groups.setdefault((env, n, name), []).append(c["return"])
        experts.setdefault((env, n, name), []).append(c["expert"])  # of the demonstrations each cell used
    random_scores = {e: random_return(e) for e, _, _ in groups} if with_random else {}
    rows = []
    for (env, n, method), returns in sorted(groups.items()):
        v = np.array(returns)
        low, high = iqm_interval(v)
        rows.append({"env": env, "num_trajs": n, "method": method, "seeds": len(v), "median": float(np.median(v)),
                     "min": float(v.min()), "max": float(v.max()), "mean": float(v.mean()), "std": float(v.std()),
                     "iqm": iqm(v), "iqm_low": low, "iqm_high": high,
                     "expert": float(np.mean(experts[(env, n, method)])),
                     "random": random_scores.get(env, float("nan"))})
    os.makedirs(out, exist_ok=True)
    dril.write_csv([cells[k] for k in sorted(cells)], os.path.join(out, "cells.csv"))
    dril.write_csv(rows, os.path.join(out, "report.csv"))
    pairs = {(name_of(method, variant, steps), name_of("bc", bc_variant_of(variant), steps))  # DRIL, its BC
             for (_, _, _, method, variant, steps) in cells if method == "dril"}
    improvement = improvement_rows(groups, sorted(pairs))
    lines = markdown_report(rows, improvement, normalised_scores(rows))
    text = "\n".join(lines) + "\n"
    dril.atomic(os.path.join(out, "report.md"), lambda tmp: pathlib.Path(tmp).write_text(text))
    print("\n".join(lines))
    plot_report(rows, os.path.join(out, "report.png"))
    if improvement:
        plot_improvement(improvement, os.path.join(out, "report_aggregate.png"))
    print(f"wrote {out}/cells.csv, report.csv, report.md, report.png"
          + (", report_aggregate.png" if improvement else ""))
    return rows


def markdown_report(rows, improvement, normalised):
    """report.md's lines: a row per env, N and method, then P(DRIL > BC) and the normalised score per N."""
    lines = ["| env | N | method | seeds | return: median [min, max] | mean ± std | IQM [95% CI] | expert | random |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {r['env']} | {r['num_trajs']} | {r['method']} | {r['seeds']} | {r['median']:.1f} [{r['min']:.1f}, "
              f"{r['max']:.1f}] | {r['mean']:.1f} ± {r['std']:.1f} | {r['iqm']:.1f} [{r['iqm_low']:.1f}, "
              f"{r['iqm_high']:.1f}] | {r['expert']:.1f} | {r['random']:.1f} |" for r in rows]
    if improvement:
        lines += ["", "Probability of improvement of DRIL over BC across the envs, per N (stratified bootstrap):", "",
                  "| N | envs | P(DRIL > BC) [95% CI] |", "| --- | --- | --- |"]
        lines += [f"| {', '.join(map(str, filter(None, [r['num_trajs'], r['dril']])))} | {r['envs']} | "
                  f"{r['probability']:.2f} [{r['low']:.2f}, {r['high']:.2f}] |" for r in improvement]
    if normalised:
        lines += ["", "Mean expert-normalised score, (return - random) / (expert - random), over the envs, per N:", "",
                  "| N | method | envs | score |", "| --- | --- | --- | --- |"]
        lines += [f"| {r['num_trajs']} | {r['method']} | {r['envs']} | {r['score']:.2f} |" for r in normalised]
    return lines


# The statistics of Agarwal et al., "Deep RL at the Edge of the Statistical Precipice" (NeurIPS 2021),
# with rliable's definitions, computed with numpy and scipy: the interquartile mean over seeds, its
# 95% percentile-bootstrap interval, and the probability of improvement with a bootstrap that
# resamples seeds within each env (stratified).
BOOTSTRAP_REPS = 2000


def iqm(scores):
    from scipy.stats import trim_mean
    return float(trim_mean(scores, 0.25))


def iqm_interval(scores):
    """The 95% percentile-bootstrap interval of the IQM over seeds (a point where there is one seed)."""
    import numpy as np
    from scipy.stats import trim_mean
    rng = np.random.default_rng(0)
    resamples = np.stack([rng.integers(len(scores), size=len(scores)) for _ in range(BOOTSTRAP_REPS)])
    samples = trim_mean(scores[resamples], 0.25, axis=1)  # the IQM of each resample
    return tuple(float(q) for q in np.quantile(samples, [0.025, 0.975]))


def probability_of_improvement(pairs):
    """P(X > Y) averaged over envs (ties count a half), for pairs [(x_seeds, y_seeds)] per env."""
    import numpy as np
    return float(np.mean([((x[:, None] > y[None]) + 0.5 * (x[:, None] == y[None])).mean() for x, y in pairs]))


def steps_label(steps):
    """A budget as a method's label carries it: 3000000 -> '3M steps'."""
    return f"{steps / 1e6:g}M steps" if steps >= 10**6 else f"{steps / 1e3:g}k steps"


def improvement_rows(groups, pairs):
    """Per N and per (DRIL label, its BC's label) of pairs, over the envs where both ran, P(DRIL > BC)
    and its stratified-bootstrap 95% interval.  A row's dril is what its label adds to "dril" (a variant,
    a budget), empty for the default."""
    import numpy as np
    rng, rows = np.random.default_rng(0), []
    for dril, bc in pairs:
        for n in sorted({n for _, n, _ in groups}):
            envs = sorted({e for e, k, m in groups if k == n and m == dril and (e, n, bc) in groups})
            pairs_n = [(np.array(groups[(e, n, dril)]), np.array(groups[(e, n, bc)])) for e in envs]
            if not pairs_n:
                continue
            resample = lambda v: v[rng.integers(len(v), size=len(v))]
            samples = [probability_of_improvement([(resample(x), resample(y)) for x, y in pairs_n])
                       for _ in range(BOOTSTRAP_REPS)]
            low, high = np.quantile(samples, [0.025, 0.975])
            rows.append({"num_trajs": n, "dril": dril[len("dril"):].strip(", "), "envs": len(pairs_n),
                         "probability": probability_of_improvement(pairs_n), "low": float(low), "high": float(high)})
    return rows


def normalised_scores(rows):
    """Per N and method, the mean over envs of (mean return - random) / (expert - random), where the
    random policy was measured (Atari's convention; MinAtar's too).  Envs with no random return are left out."""
    scores = {}
    for r in rows:
        if math.isfinite(r["random"]) and r["expert"] != r["random"]:
            scores.setdefault((r["num_trajs"], r["method"]), []).append(
                (r["mean"] - r["random"]) / (r["expert"] - r["random"]))
    return [{"num_trajs": n, "method": m, "envs": len(v), "score": sum(v) / len(v)}
            for (n, m), v in sorted(scores.items(), key=lambda kv: (kv[0][0], kv[0][1] != "bc", kv[0][1]))]


def plot_improvement(rows, path):
    """The aggregate beside the per-env plots: P(DRIL > BC) against N with its 95% interval."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(4.5, 3.8))
    for dril, colour in zip(sorted({r["dril"] for r in rows}), plt.cm.tab10.colors * 3):
        line = [r for r in rows if r["dril"] == dril]
        ax.errorbar([r["num_trajs"] for r in line], [r["probability"] for r in line], fmt="o-", capsize=4,
                    color=colour, label=dril or None, yerr=[[r["probability"] - r["low"] for r in line],
                                                            [r["high"] - r["probability"] for r in line]])
    if any(r["dril"] for r in rows):
        ax.legend(fontsize=8)
    ax.axhline(0.5, color="grey", ls=":")
    ax.set(xlabel="expert trajectories N", ylabel="P(DRIL > BC), 95% CI", ylim=(0, 1),
           xticks=sorted({r["num_trajs"] for r in rows}),
           title=f"probability of improvement over {rows[0]['envs']} envs")
    fig.tight_layout()
    fig.savefig(path + ".tmp.png", dpi=100)
    os.replace(path + ".tmp.png", path)
    plt.close(fig)


def plot_report(rows, path):
    """Figures 3a / 4: return against N per env, line = median, band = min-max over seeds (the paper's)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    envs = sorted({r["env"] for r in rows})
    methods = sorted({r["method"] for r in rows}, key=lambda m: (m not in ("bc", "dril"), m))  # bc, dril, the rest
    others = [c for i, c in enumerate(plt.cm.tab10.colors) if i not in (0, 3)]  # tab10 less its blue and red
    colours = dict(zip(methods, ("tab:red", "tab:blue", *others * 4)))
    cols = min(4, len(envs))  # rows of at most four panels
    rows_of_panels = -(-len(envs) // cols)
    entries = len(methods) + 2  # one legend under the panels: the methods, the expert, the random policy
    legend_cols = 1 if max(map(len, methods)) > 40 else min(entries, 4)
    legend_height = 0.17 * -(-entries // legend_cols) + 0.1
    height = 3.8 * rows_of_panels + legend_height
    fig, axes = plt.subplots(rows_of_panels, cols, figsize=(4.5 * cols, height), squeeze=False)
    for ax in axes.flat[len(envs):]:
        ax.set_visible(False)
    for ax, env in zip(axes.flat, envs):
        for method in methods:
            pts = sorted((r["num_trajs"], r["median"], r["min"], r["max"]) for r in rows
                         if r["env"] == env and r["method"] == method)
            if pts:
                n, median, lo, hi = zip(*pts)
                ax.plot(n, median, "o-", color=colours[method],
                        label=method.upper() if method in ("bc", "dril") else method)
                ax.fill_between(n, lo, hi, color=colours[method], alpha=0.2)
        first = next(r for r in rows if r["env"] == env)
        ax.axhline(first["expert"], color="black", ls="--", label="expert")
        if math.isfinite(first["random"]):  # nan with --no-random: no line, no legend entry
            ax.axhline(first["random"], color="grey", ls=":", label="random")
        ax.set(title=env, xlabel="expert trajectories N", ylabel="true return",
               xticks=sorted({r["num_trajs"] for r in rows if r["env"] == env}))
    legend = {}  # each label once, from whichever panel drew it
    for ax in axes.flat[:len(envs)]:
        legend.update(zip(*reversed(ax.get_legend_handles_labels())))
    fig.legend(legend.values(), legend.keys(), loc="lower center", ncol=legend_cols, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, legend_height / height, 1, 1))
    fig.savefig(path + ".tmp.png", dpi=100)
    os.replace(path + ".tmp.png", path)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------
# What experiments need beyond a run: demonstrations written and read in other layouts, a run's saved
# policy read back, its metrics as TensorBoard events.
# ------------------------------------------------------------------------------------------------


def versions():
    import importlib.metadata as md
    return {p: md.version(p) for p in ["gymnasium", "torch", "numpy"]}


def write_demos(path, obs, actions, lengths, returns, meta):
    """A demos file as dril.py reads it, checked as dril.py checks one before anything is written (Atari files
    hold single frames, which dril.py stacks)."""
    import numpy as np
    import dril
    fields = {"obs": obs, "actions": actions, "episode_lengths": np.asarray(lengths),
              "episode_returns": np.asarray(returns, dtype=float), "meta": json.dumps(meta)}
    dril.check_demo_fields(f"demonstrations for {path} (nothing written)", fields)
    dril.atomic(path, lambda tmp: np.savez_compressed(tmp, **fields), suffix=".npz")


def read_minari(dataset_id):
    """A local Minari dataset as demos arrays: each episode's observations but the last, its actions, length and
    return (the sum of its rewards); never downloads."""
    import numpy as np
    try:
        import minari
    except ImportError:
        fail(f"minari:{dataset_id} needs the minari package: pip install -r requirements-extras.txt")
    try:
        dataset = minari.load_dataset(dataset_id)
        episodes = list(dataset.iterate_episodes())
        env_id = dataset.spec.env_spec.id if dataset.spec.env_spec is not None else None
    except FileNotFoundError:
        fail(f"minari:{dataset_id}: no such dataset in the local Minari root ({minari.storage.get_dataset_path('')});"
             f" download it with `minari download {dataset_id}` or write one with bench/export_minari.py")
    except Exception as e:  # a broken or foreign dataset
        fail(f"minari:{dataset_id}: not a readable Minari dataset ({type(e).__name__}: {e})")
    if not episodes or not all(isinstance(e.observations, np.ndarray) for e in episodes):
        fail(f"minari:{dataset_id}: expected episodes with array observations")
    meta = {"env_id": env_id, "expert": f"minari:{dataset_id} ({dataset.storage.metadata.get('algorithm_name') or 'unknown expert'})"}
    return {"obs": np.concatenate([e.observations[:-1] for e in episodes]),
            "actions": np.concatenate([e.actions for e in episodes]),
            "episode_lengths": np.array([len(e.actions) for e in episodes]),
            "episode_returns": np.array([float(np.sum(e.rewards)) for e in episodes]), "meta": json.dumps(meta)}


def read_demos(source):
    """The arrays of a demos file: dril.py's .npz, the observations/actions/dones/rewards layout of other
    libraries (whole episodes only), or minari:ID."""
    import numpy as np
    if source.startswith("minari:"):
        return read_minari(source[len("minari:"):])
    try:
        with np.load(source, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as e:  # missing, truncated or foreign
        fail(f"demos file {source} is not a readable .npz ({type(e).__name__}: {e})")
    if "obs" not in data and {"observations", "actions", "dones", "rewards"} <= set(data):
        ends = np.flatnonzero(data["dones"].astype(bool)) + 1
        if not ends.size:
            fail(f"demos file {source}: dones marks no episode's end, expected at least one episode")
        data = {"obs": data["observations"][:ends[-1]], "actions": data["actions"][:ends[-1]],
                "episode_lengths": np.diff(np.r_[0, ends]),
                "episode_returns": np.add.reduceat(data["rewards"][:ends[-1]], np.r_[0, ends[:-1]]),
                **({"meta": data["meta"]} if "meta" in data else {})}
    missing = [k for k in ("obs", "actions", "episode_lengths", "episode_returns") if k not in data]
    if missing:
        fail(f"demos file {source} lacks {missing}; expected obs, actions, episode_lengths, episode_returns (and "
             "meta), or observations, actions, dones and rewards")
    return data


def import_demos(source, out, env_id=None):
    """--import-demos: SOURCE (minari:ID or the observations/actions/dones layout) written as a dril.py demos file."""
    import dril
    data = read_demos(source)
    meta = dril.check_demo_fields(f"demos {source}", data)
    if env_id:
        meta["env_id"] = env_id
    write_demos(out, data["obs"], data["actions"], data["episode_lengths"], data["episode_returns"], meta)
    print(f"wrote {out}: {len(data['episode_lengths'])} episodes of {meta.get('env_id', 'an unnamed env')}")


def load_policy(path):
    """A policy.pt (or bc_policy.pt) of a dril.py run as the ActorCritic it was saved from."""
    import torch
    import dril
    saved = torch.load(path, weights_only=True, map_location="cpu")
    config = argparse.Namespace(**{**saved["config"], "device": "cuda" if torch.cuda.is_available() else "cpu"})
    policy = dril.ActorCritic(config.family, *dril.env_spaces(config), saved["obs_mean"], saved["obs_std"])
    policy.load_state_dict(saved["policy"])
    return policy.to(config.device)


def tensorboard(run):
    """--tensorboard: a run's metrics.csv (finished or running) as TensorBoard events in RUN/tensorboard."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        fail("--tensorboard needs the tensorboard package: pip install tensorboard")
    path = os.path.join(run, "metrics.csv")
    if not os.path.isfile(path):
        fail(f"--tensorboard {run}: no metrics.csv there, expected a dril.py run's folder")
    with open(path) as f:
        rows = list(csv.DictReader(f))
    writer = SummaryWriter(os.path.join(run, "tensorboard"))
    for row in rows:
        for key, value in row.items():
            if key != "env_steps" and math.isfinite(float(value)):
                writer.add_scalar(key, float(value), int(row["env_steps"]))
    writer.close()
    print(f"wrote {len(rows)} updates to {run}/tensorboard")


def int_list(text):
    try:
        return [int(v) for v in text.split(",")]
    except ValueError:
        fail(f"{text!r}: expected comma-separated integers")


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "),
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.error = lambda message: fail(message)
    p.add_argument("--grid", choices=sorted(GRIDS), help="a named grid")
    p.add_argument("--env", help="comma-separated env ids (instead of --grid)")
    p.add_argument("--num-trajs", default="1,3,5", help="comma-separated demonstration counts")
    p.add_argument("--seeds", help="comma-separated seeds (default: 0,1,2, or a grid's own)")
    p.add_argument("--methods", default="bc,dril", help="comma-separated methods (bc, dril)")
    p.add_argument("--runs", default=None, help="folder of the cells (default runs/sweep-<grid or env>)")
    p.add_argument("--engine", choices=["local", "ray"], default="local", help="process pool or Ray")
    p.add_argument("--workers", type=int, default=None, help="parallel cells (default: the CPU cores)")
    p.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    p.add_argument("--report", metavar="SOURCE", nargs="+",
                   help="only aggregate: sweep folders and/or cells.csv files (a later one's cells replace an earlier one's)")
    p.add_argument("--report-out", metavar="DIR", help="where --report writes (default: its first folder)")
    p.add_argument("--no-random", action="store_true", help="skip the random-policy baseline in the report")
    p.add_argument("--dry-run", action="store_true", help="print the cells and the cost estimate, run nothing")
    p.add_argument("--import-demos", metavar="SOURCE",
                   help="write SOURCE (minari:ID, or an .npz of observations, actions, dones, rewards) to --out")
    p.add_argument("--out", help="the demos file --import-demos writes")
    p.add_argument("--env-id", help="with --import-demos: the env the demonstrations are of, where SOURCE names none")
    p.add_argument("--tensorboard", metavar="RUN", help="write RUN/metrics.csv as TensorBoard events")
    args = p.parse_args(argv)
    if args.import_demos:
        if not args.out:
            fail("--import-demos needs --out PATH, the demos file to write")
        return import_demos(args.import_demos, args.out, args.env_id)
    if args.tensorboard:
        return tensorboard(args.tensorboard)
    if args.report:
        report(args.report, args.report_out, not args.no_random)
        return
    if args.grid:
        g = GRIDS[args.grid]
        seeds = int_list(args.seeds) if args.seeds else g["seeds"]  # e.g. one seed of a grid first
        cells = cells_of(g["envs"], g["num_trajs"], seeds, g["methods"], g["flags"] + extra, g.get("variants"))
        runs = args.runs or os.path.join("runs", f"sweep-{args.grid}")
    elif args.env:
        methods = args.methods.split(",")
        bad = [m for m in methods if m not in ("bc", "dril")]
        if bad:
            fail(f"--methods {args.methods!r}: unknown {bad}, expected bc and/or dril")
        cells = cells_of(args.env.split(","), int_list(args.num_trajs), int_list(args.seeds or "0,1,2"), methods,
                         extra)
        runs = args.runs or os.path.join("runs", "sweep-" + args.env.replace(",", "+").replace("/", "_"))
    else:
        fail("give --grid NAME, --env IDS or --report DIR")
    if args.workers is not None and args.workers < 1:
        fail(f"--workers {args.workers}: expected a positive integer")
    steps, cpu_hours = estimate(cells)
    print(f"{len(cells)} cells, {steps:,} env steps of RL, about {cpu_hours:.2f} CPU-hours at the measured "
          "throughput (steps/s: " + ", ".join(f"{k} {v:.0f}" for k, v in MEASURED_STEPS_PER_SECOND.items()) + ")")
    if args.dry_run:
        for c in cells:
            print(" ".join(cell_command(c, runs)[1:]))
        return
    failures = sweep(cells, runs, args.engine, args.workers, args.address)
    report(runs, with_random=not args.no_random)
    if failures:
        sys.exit(1)


if __name__ == "__main__":
    main()
