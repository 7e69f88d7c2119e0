#!/usr/bin/env bash
# Regenerate every recorded result under benchmarks/results/ with the current code, in order (about
# 175 minutes on the 2-core machine). One command per result; benchmarks/README.md lists them.
# Run from the repository root with the venv set up (`make venv`); pass names to run only some:
#   bash benchmarks/regenerate.sh bench bench-N3 evaluate
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH"
all=(exact_solvers surrogate_targets dqn_targets bench bench-overcomplete bench-N3 evaluate reproduce npc_drive codegen scale models_that_move moving_surrogate output_feedback learning_at_scale learning_curve coupled_exact)
targets=("${@:-${all[@]}}")
for target in "${targets[@]}"; do
    echo "== $target"
    case "$target" in
        exact_solvers) python benchmarks/exact_solvers.py ;;
        surrogate_targets) python benchmarks/surrogate_targets.py ;;
        dqn_targets) python benchmarks/dqn_targets.py ;;
        npc_drive) python benchmarks/npc_drive.py ;;
        codegen) python benchmarks/codegen.py ;;
        scale) python benchmarks/scale.py ;;
        models_that_move) python benchmarks/models_that_move.py ;;
        moving_surrogate) python benchmarks/moving_surrogate.py ;;
        output_feedback) python benchmarks/output_feedback.py ;;
        learning_at_scale) python benchmarks/learning_at_scale.py ;;
        learning_curve) python benchmarks/learning_curve.py ;;
        coupled_exact) python benchmarks/coupled_exact.py ;;
        # trains surrogates/paper-N<h>-default (and its datasets) where missing, for each horizon
        bench) mpcq bench --horizon 1,2,3,5,8,10,12,15,20 --train --out benchmarks/results/bench ;;
        # per-channel surrogates (surrogates/overcomplete-m<m>-N<h>-default) trained where missing
        bench-overcomplete)
            for m in 32 64 128; do
                mpcq bench --scenario "overcomplete-m$m" --horizon 1,3,5 --train \
                    --out "benchmarks/results/bench-overcomplete-m$m"
            done
            ;;
        # the Quickstart's main job ends with this one (its surrogate from `bench` above)
        bench-N3) mpcq bench --horizon 3 ;;
        evaluate) mpcq evaluate surrogates/paper-N3-default ;;
        # datasets and models stay under figures/ (ignored); the report and figures are recorded
        reproduce)
            mpcq reproduce --out figures
            mkdir -p benchmarks/results/reproduce
            cp figures/report.md figures/numbers.json figures/fig*.png benchmarks/results/reproduce/
            ;;
        *) echo "unknown result '$target'; choose from ${all[*]}" >&2; exit 2 ;;
    esac
done
