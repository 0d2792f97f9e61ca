#!/bin/bash
# navfleet on SLURM, part 2 of 2: one actor node per array task, submitted by learner.sbatch with
# NAVFLEET_CONNECT (the learner's router) and NAVFLEET_RUN in the environment; nav-actor reads both.
#   sbatch --array=0-7 --export=ALL,NAVFLEET_CONNECT=tcp/LEARNER_HOST:7447,NAVFLEET_RUN=RUN deploy/slurm/actors.sbatch
# CPU only: no --gres line; the simulator and the policy's inference run on the cores.
#SBATCH --job-name=navfleet-actors
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=32
#SBATCH --time=48:00:00
#SBATCH --output=%x-%A_%a.out
set -euo pipefail
: "${NAVFLEET_CONNECT:?set by learner.sbatch: the learner router endpoint, tcp/HOST:7447}"

# One worker per core (torch threads 1 each); worker ids a<task>w<i> are unique across the array. The learner
# tells the actors to stop at the end (or before a requeue): nav-actor then exits 0 and the task ends.
exec nav-actor --workers "${SLURM_CPUS_PER_TASK:-1}" --id-prefix "a${SLURM_ARRAY_TASK_ID:-0}w" --device cpu \
    --connect-timeout 600
