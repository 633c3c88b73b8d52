"""The table of bench/minatar_signal.sh: for each cell and kind of uncertainty, the members' lowest loss on the
held-out expert episode over the epoch counts (against a uniform guess, ln |A|), for each C_U form the highest AUC of
a random policy's pairs against the held-out expert's, and the +1 shares at 300 epochs (MinAtar's default).

    python bench/signal_table.py results/minatar_signal
"""
import glob
import json
import math
import os
import sys

import gymnasium as gym

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402

FORMS = ("probs", "logits", "log-probs")
EPOCHS = [10, 30, 100, 300, 1000]  # bench/minatar_signal.sh's


def main(folder):
    paths = sorted(glob.glob(os.path.join(folder, "*", "disagreement.json")))
    if not paths:
        sys.exit(f"signal_table.py: error: no */disagreement.json in {folder!r}; expected bench/minatar_signal.sh's "
                 "folder")
    print("| cell | members | held-out loss: lowest (epochs) | uniform guess, ln \\|A\\| | AUC random vs held-out, "
          "highest over 10-1000 epochs: probs / logits / log-probs | +1 share random, held-out (log-probs, 300 "
          "epochs) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for path in paths:
        d = json.load(open(path))
        rows = d["rows"]
        if [r["epoch"] for r in rows] != EPOCHS:
            sys.exit(f"signal_table.py: error: {path!r} has epochs {[r['epoch'] for r in rows]}; expected {EPOCHS}")
        dril.family_of(d["env"])  # registers MinAtar's ids
        num_actions = gym.make(d["env"]).action_space.n
        game, n, kind = os.path.basename(os.path.dirname(path)).rsplit("_", 2)
        best = min(rows, key=lambda r: r["heldout_loss"])
        aucs = " / ".join(f"{max(r['sets'][f'random, {f}']['auc_vs_heldout'] for r in rows):.2f}" for f in FORMS)
        at300 = rows[EPOCHS.index(300)]["sets"]
        print(f"| {game} N = {n[1:]} | {kind} | {best['heldout_loss']:.2f} ({best['epoch']}) | "
              f"{math.log(num_actions):.2f} | {aucs} | {at300['random, log-probs']['plus_one_share']:.2f}, "
              f"{at300['heldout, log-probs']['plus_one_share']:.2f} |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "results/minatar_signal")
