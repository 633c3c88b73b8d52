"""Does a change of dril.py keep its results?  Runs dril.py at small budgets on five envs (one per kind of
network and action space) and compares results.json and metrics.csv with those of another checkout.

    python bench/same_results.py record runs/same-before --dril /path/to/old/checkout/dril.py
    python bench/same_results.py record runs/same-after
    python bench/same_results.py compare runs/same-before runs/same-after

`record` also stops a LunarLander run after its second checkpoint (SIGTERM), resumes it with
`dril.py --resume` and runs the same flags uninterrupted: `compare` checks that the two end alike.
Paths, timings and the commit are set aside, and so are the recorded flags (results.json's config), whose
differences are listed; every other value of results.json and metrics.csv must be equal to the last digit.  Exit status 1 where anything differs.
"""
import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = ["--total-steps", "8192", "--ensemble-epochs", "20", "--bc-epochs", "20", "--eval-episodes", "3"]
RUNS = {
    "lunarlander": ["--env", "LunarLander-v3", *SMALL],
    "cartpole": ["--env", "CartPole-v1", "--num-trajs", "1", *SMALL],
    "lunarlander-continuous": ["--env", "LunarLanderContinuous-v3", *SMALL],
    "minatar-breakout": ["--env", "MinAtar/Breakout-v1", "--total-steps", "8192", "--ensemble-epochs", "5",
                         "--bc-epochs", "5", "--eval-episodes", "3"],
    "pong": ["--env", "PongNoFrameskip-v4", "--num-trajs", "1", "--total-steps", "4096", "--num-envs", "4",
             "--ensemble-epochs", "1", "--bc-epochs", "1", "--eval-episodes", "1", "--max-episode-steps", "4000"],
}
RESUMED = ["--env", "LunarLander-v3", "--total-steps", "16384", "--ensemble-epochs", "20", "--bc-epochs", "20",
           "--eval-episodes", "3", "--checkpoint-every", "4096"]
SET_ASIDE = {"out", "demos", "resume", "commit", "steps_per_second", "device", "threads"}


def record(folder, dril):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for name, flags in RUNS.items():
        print(f"{name}: {' '.join(flags)}", flush=True)
        subprocess.run([sys.executable, dril, *flags, "--out", os.path.join(folder, name)], check=True, env=env,
                       stdout=subprocess.DEVNULL)
    subprocess.run([sys.executable, dril, *RESUMED, "--out", os.path.join(folder, "uninterrupted")], check=True,
                   env=env, stdout=subprocess.DEVNULL)
    stopped = os.path.join(folder, "resumed")
    proc = subprocess.Popen([sys.executable, dril, *RESUMED, "--out", stopped], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    metrics = os.path.join(stopped, "metrics.csv")
    while proc.poll() is None and not (os.path.exists(metrics) and rows(metrics) and
                                       len(rows(metrics)) >= 5):  # past the first checkpoint (update 2)
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    proc.wait()
    if os.path.exists(os.path.join(stopped, "results.json")):
        sys.exit("the run to be resumed ended before the signal; nothing was resumed")
    subprocess.run([sys.executable, dril, "--resume", stopped], check=True, env=env, stdout=subprocess.DEVNULL)


def rows(path):
    try:
        with open(path) as f:
            return list(csv.DictReader(f))
    except (OSError, csv.Error):
        return []


def comparable(value):
    """A results.json or metrics row without what may differ between two checkouts."""
    if isinstance(value, dict):
        return {k: comparable(v) for k, v in value.items() if k not in SET_ASIDE}
    if isinstance(value, list):
        return [comparable(v) for v in value]
    return value


def differences(a, b):
    """What differs between two runs' files: (differences, the flags whose recorded value differs, which the
    comparison reports and sets aside: a flag of one checkout only, or one spelt anew, e.g. None as 0)."""
    found = []
    with open(os.path.join(a, "results.json")) as f, open(os.path.join(b, "results.json")) as g:
        ra, rb = comparable(json.load(f)), comparable(json.load(g))
    ca, cb = ra.pop("config"), rb.pop("config")
    flags = sorted(f"{k}: {ca.get(k, '-')} / {cb.get(k, '-')}" for k in set(ca) | set(cb) if ca.get(k, "-") != cb.get(k, "-"))
    if ra != rb:
        found.append(f"results.json: {json.dumps(ra)[:600]} != {json.dumps(rb)[:600]}")
    ma, mb = (comparable(rows(os.path.join(x, "metrics.csv"))) for x in (a, b))
    if ma != mb:
        first = next((i for i, (x, y) in enumerate(zip(ma, mb)) if x != y), min(len(ma), len(mb)))
        found.append(f"metrics.csv: {len(ma)} and {len(mb)} rows, first different row {first}")
    return found, flags


def compare(before, after):
    pairs = [(os.path.join(before, n), os.path.join(after, n), n) for n in [*RUNS, "uninterrupted"]]
    pairs += [(os.path.join(after, "uninterrupted"), os.path.join(after, "resumed"), "resumed (after)")]
    failed = False
    for a, b, name in pairs:
        found, only = differences(a, b)
        note = f" (recorded flags that differ, set aside: {'; '.join(only)})" if only else ""
        print(f"{name}: {'DIFFERENT' if found else 'identical'}{note}")
        for line in found:
            print("   ", line)
        failed |= bool(found)
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("record", help="run the five envs and the resumed run into FOLDER")
    r.add_argument("folder")
    r.add_argument("--dril", default=os.path.join(ROOT, "dril.py"), help="the dril.py to run")
    c = sub.add_parser("compare", help="compare two recorded folders")
    c.add_argument("before")
    c.add_argument("after")
    a = p.parse_args()
    record(a.folder, a.dril) if a.command == "record" else compare(a.before, a.after)
