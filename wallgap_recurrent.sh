#!/usr/bin/env bash
# hSFA on MiniWorld-WallGap-v0 with PPO or RecurrentPPO: 300,000 steps on precomputed
# features, then 100 evaluation episodes. A stopped run continues where its checkpoint left it
# when the script is run again (--resume); a finished one is only evaluated again.
#
#   SEED=0 ALGO=recurrent-ppo ./wallgap_recurrent.sh
#   ./wallgap_recurrent.sh 0 ppo                  # SEED and ALGO as arguments
#
# Into runs/wallgap_memory/WallGap_hsfa_<ALGO>_s<SEED>; PYTHON overrides .venv/bin/python.
set -euo pipefail

SEED=${1:-${SEED:-}}
ALGO=${2:-${ALGO:-}}
if [[ ! $SEED =~ ^[0-9]+$ ]]; then
    echo "usage: SEED=<whole number> ALGO=ppo|recurrent-ppo $0 (got SEED='$SEED')" >&2
    exit 2
fi
case $ALGO in
    ppo | recurrent-ppo) ;;
    *)
        echo "usage: SEED=<whole number> ALGO=ppo|recurrent-ppo $0 (got ALGO='$ALGO')" >&2
        exit 2
        ;;
esac

cd "$(dirname "$0")"
PYTHON=${PYTHON:-.venv/bin/python}
MODEL=/work/wt2/models/wallgap_hsfa.pt
RUN=runs/wallgap_memory/WallGap_hsfa_${ALGO}_s${SEED}

"$PYTHON" -m experiments.train --env MiniWorld-WallGap-v0 --extractor hsfa --algo "$ALGO" \
    --model "$MODEL" --precompute-features --steps 300000 --seed "$SEED" --threads 1 \
    --no-progress --resume --run-dir "$RUN"
"$PYTHON" -m experiments.evaluate "$RUN" --episodes 100 --no-random --overwrite --no-progress
