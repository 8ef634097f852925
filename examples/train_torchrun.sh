#!/usr/bin/env bash
# Multi-node training with torchrun: run this script once on every node (same DATA and RUN
# paths on a shared filesystem). Lightning reads the rank layout torchrun exports, so
# --devices / --num-nodes must equal --nproc-per-node / --nnodes.
#
#   NODES=2 GPUS=8 NODE_RANK=0 MASTER=node0.example:29500 examples/train_torchrun.sh   # node 0
#   NODES=2 GPUS=8 NODE_RANK=1 MASTER=node0.example:29500 examples/train_torchrun.sh   # node 1
#
# Resume (on these or other nodes, same RUN folder): add --resume; the run continues from
# RUN/checkpoints/last.ckpt with the same global batch (keep NODES x GPUS and the batch size).
set -euo pipefail

NODES=${NODES:-2}
GPUS=${GPUS:-8}
NODE_RANK=${NODE_RANK:?set NODE_RANK (0 .. NODES-1)}
MASTER=${MASTER:?set MASTER=host:port of node 0}
DATA=${DATA:-data/world}
RUN=${RUN:-runs/mw-${NODES}x${GPUS}}
# global batch = per-process batch x GPUS x NODES; lr scaled linearly from 2e-4 at a global
# batch of 16 (the sumo-6s reference): see README "Scaling out"
BATCH=${BATCH:-16}
LR=${LR:-$(python -c "print(2e-4 * ${BATCH} * ${GPUS} * ${NODES} / 16)")}

torchrun --nnodes "${NODES}" --nproc-per-node "${GPUS}" --node-rank "${NODE_RANK}" \
    --rdzv-backend c10d --rdzv-endpoint "${MASTER}" --rdzv-id "momworld-${RUN//\//-}" \
    "$(command -v momworld)" train "${DATA}" --preset sumo-6s --out "${RUN}" \
    --devices "${GPUS}" --num-nodes "${NODES}" --accelerator gpu --no-progress \
    --set "train.batch_size=${BATCH}" --set "train.lr=${LR}" "$@"
