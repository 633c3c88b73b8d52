#!/usr/bin/env bash
# Figure 2's runtime (both solvers) and the kappa table of Example 1, as recorded in RESULTS.md.
# Usage: bash bench/tabular.sh   (from the repository root; writes results/figure2/figure2.{png,json}, results/kappa/kappa_example1.md)
set -euo pipefail
cd "$(dirname "$0")/.."
echo "== python tabular.py (Q-learning, the default) -> results/figure2/figure2.png"
/usr/bin/time -f "wall %e s, max RSS %M KB" python tabular.py --out results/figure2
echo "== python tabular.py --solver exact"
/usr/bin/time -f "wall %e s, max RSS %M KB" python tabular.py --solver exact --out runs/tabular-exact --no-plot
echo "== kappa, Example 1"
{
  echo "| T | N | kappa (exact posterior) | kappa, E = 5: median [q05, q95] | kappa, E = 25: median [q05, q95] |"
  echo "| --- | --- | --- | --- | --- |"
  for T in 2 10 100 500; do
    for N in 1 5 10; do
      exact=$(python kappa.py --example 1 --horizon $T --demos $N --exact-posterior --json | python -c "import json,sys; print(f\"{json.load(sys.stdin)['kappa']:.4g}\")")
      row="| $T | $N | $exact"
      for E in 5 25; do
        row="$row | $(python kappa.py --example 1 --horizon $T --demos $N --ensemble-size $E --samples 1000 --seed 0 --json | python -c "import json,sys; s=json.load(sys.stdin)['kappa_samples']; print(f\"{s['median']:.3g} [{s['q05']:.3g}, {s['q95']:.3g}]\")")"
      done
      echo "$row |"
    done
  done
} | tee results/kappa/kappa_example1.md
