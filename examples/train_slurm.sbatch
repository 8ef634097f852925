#!/usr/bin/env bash
# Multi-node training under SLURM: one task per GPU, Lightning reads SLURM's rank layout
# (SLURM_PROCID, SLURM_LOCALID, SLURM_NNODES), so --devices / --num-nodes must equal
# --ntasks-per-node / --nodes below.
#
#   sbatch examples/train_slurm.sbatch                 # a new run
#   sbatch examples/train_slurm.sbatch --resume        # continue RUN from its last checkpoint
#
# RUN must be on a filesystem every node sees: rank 0 writes RUN/checkpoints/last.ckpt (every
# train.checkpoint_every_steps steps and at each epoch end), best.ckpt, last.safetensors and
# RUN/csv; a requeued or resubmitted job, on any nodes, resumes from it with --resume.
#SBATCH --job-name=momworld-train
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=8
#SBATCH --gpus-per-node=8
#SBATCH --cpus-per-task=8
#SBATCH --time=24:00:00
#SBATCH --requeue
#SBATCH --output=%x-%j.out
set -euo pipefail

DATA=${DATA:-data/world}
RUN=${RUN:-runs/mw-slurm}
BATCH=${BATCH:-16}  # per process; global batch = BATCH x nodes x tasks per node
GLOBAL=$(( BATCH * SLURM_NNODES * SLURM_NTASKS_PER_NODE ))
LR=$(python -c "print(2e-4 * ${GLOBAL} / 16)")  # linear scaling from 2e-4 at 16

# dataloader workers and BLAS share the task's CPUs
export OMP_NUM_THREADS=1
srun momworld train "${DATA}" --preset sumo-6s --out "${RUN}" \
    --devices "${SLURM_NTASKS_PER_NODE}" --num-nodes "${SLURM_NNODES}" --accelerator gpu \
    --no-progress --set "train.batch_size=${BATCH}" --set "train.lr=${LR}" "$@"
