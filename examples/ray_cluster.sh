#!/usr/bin/env bash
# The data stages on a Ray cluster (pip install 'momworld[ray]' on every node; DATA on a
# filesystem every node sees). Start the cluster once:
#
#   ray start --head --port 6379                       # on the head node
#   ray start --address HEAD:6379                      # on every other node
#
# then run the stages from any node of the cluster; --workers is the number of chunks (scenes,
# cache shards, sample chunks, routes) in flight, one CPU each. An interrupted stage resumes
# when the same command is run again, on either executor.
set -euo pipefail

ADDR=${ADDR:-auto}           # "auto": the cluster this node belongs to
W=${W:-64}                   # chunks in flight (the cluster's CPUs)
DATA=${DATA:-data/world}

momworld generate --out "${DATA}" --scenes 20000 --seconds 30 --seed 0 --workers "${W}" \
    --executor ray --ray-address "${ADDR}"
momworld vocab "${DATA}" --size 8192 --out "${DATA}/vocab.npy"
momworld targets "${DATA}" --vocab "${DATA}/vocab.npy" --workers "${W}" \
    --executor ray --ray-address "${ADDR}"
# training: examples/train_torchrun.sh or examples/train_slurm.sbatch
momworld eval "${DATA}" --checkpoint runs/mw --executor ray --ray-address "${ADDR}"
momworld drive --planner momworld --checkpoint runs/mw --workers "${W}" \
    --executor ray --ray-address "${ADDR}" --out runs/drive-mw
