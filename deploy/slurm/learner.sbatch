#!/bin/bash
# navfleet on SLURM, part 1 of 2: the learner node (GPU if any; the router runs inside nav-learner) plus the
# evaluator beside it, then the actor array (slurm/actors.sbatch) pointed at this node by environment.
#   sbatch deploy/slurm/learner.sbatch                  # edit the #SBATCH lines and the variables first
#SBATCH --job-name=navfleet-learner
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --gres=gpu:1
#SBATCH --time=48:00:00
#SBATCH --output=%x-%j.out
set -euo pipefail

export NAVFLEET_RUN=${NAVFLEET_RUN:-ppo-$SLURM_JOB_ID}    # run id: nav/<run>/... keys; read by every CLI
RUN_DIR=${RUN_DIR:-$PWD/runs/$NAVFLEET_RUN}               # on a filesystem the evaluator can read
DATA=${DATA:-$PWD/data/pointnav}                          # `nav-dataset build` folder, shared
PORT=${PORT:-7447}
ACTOR_NODES=${ACTOR_NODES:-8}                              # array size of the actor job
ROUTER=tcp/$(hostname --fqdn):$PORT                        # what actors and the evaluator connect to

[ -d "$DATA/train" ] || nav-dataset build --out "$DATA" --preset paper --jobs "$SLURM_CPUS_PER_TASK"

# The actors learn the router address from NAVFLEET_CONNECT (sbatch --export passes it to every array task).
sbatch --array=0-$((ACTOR_NODES - 1)) --export=ALL,NAVFLEET_CONNECT=$ROUTER,NAVFLEET_RUN=$NAVFLEET_RUN \
    "$(dirname "$0")/actors.sbatch"

# The evaluator: every checkpoint once, in order, on the unseen pairs (a second process on this node).
NAVFLEET_CONNECT=$ROUTER nav-eval --dataset "$DATA" --split unseen_pairs --watch "$RUN_DIR" --workers 2 \
    --no-progress &
EVAL=$!

nav-learner --service.endpoint "tcp/0.0.0.0:$PORT" --service.out "$RUN_DIR" \
    --episode_file "$DATA/train/train.json.gz" --total_env_steps 100000000 \
    --service.checkpoint_every 50 --service.min_workers 1 --no-progress --log_every 10
# The learner told the actors to stop; let the evaluator finish the last checkpoint, then end it.
sleep 600; kill -TERM "$EVAL" 2>/dev/null || true; wait
