#!/bin/bash
# navfleet on SLURM, part 1 of 2: the learner node (its GPU; the router runs inside nav-learner) plus the
# evaluator beside it, then the actor array (slurm/actors.sbatch) pointed at this node by environment.
#   sbatch deploy/slurm/learner.sbatch                  # from the checkout; edit the #SBATCH lines and variables
# Preemption and the time limit: 90 s before the end SLURM sends USR1 to this script (B:), which stops the
# learner (it saves a checkpoint), requeues the job and exits; the requeued job keeps its id, so the run id and
# folder are the same and `--service.resume auto` continues from the newest checkpoint (habitat-lab's
# multi_node_slurm.sh uses the same two lines; there the Python trainer traps USR1 and calls scontrol requeue).
#SBATCH --job-name=navfleet-learner
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --gres=gpu:1
#SBATCH --time=48:00:00
#SBATCH --output=%x-%j.out
#SBATCH --open-mode=append
#SBATCH --signal=B:USR1@90
#SBATCH --requeue
set -euo pipefail

export NAVFLEET_RUN=${NAVFLEET_RUN:-ppo-${SLURM_JOB_ID:?run this with sbatch}}  # run id; read by every CLI
RUN_DIR=${RUN_DIR:-$PWD/runs/$NAVFLEET_RUN}               # on a filesystem the evaluator can read
DATA=${DATA:-$PWD/data/pointnav}                          # `nav-dataset build` folder, shared
PORT=${PORT:-7447}
ACTOR_NODES=${ACTOR_NODES:-8}                              # array size of the actor job
EVAL_WORKERS=${EVAL_WORKERS:-2}                            # nav-eval's share of this node's CPUs
CPUS=${SLURM_CPUS_PER_TASK:-1}
LEARNER_THREADS=$(( CPUS > EVAL_WORKERS ? CPUS - EVAL_WORKERS : 1 ))  # torch threads: the rest of the allocation
ROUTER=tcp/$(hostname --fqdn):$PORT                        # what actors and the evaluator connect to

# Trapped from the start (USR1's default action would kill the job without a requeue).
REQUEUE=0 LEARNER=
# shellcheck disable=SC2329  # invoked by the trap
on_usr1() {
    echo "learner.sbatch: the time limit is near: checkpoint, stop, requeue" >&2
    REQUEUE=1
    if [ -n "$LEARNER" ]; then kill -TERM "$LEARNER" 2>/dev/null || true; fi  # it saves a checkpoint, stops actors
}
trap on_usr1 USR1

# sbatch runs a copy of this file from slurmd's spool folder, so $0 is not beside actors.sbatch: take the
# submitted path from the job record (scontrol's Command=), else the checkout the job was submitted from.
SCRIPT=$(scontrol show job "$SLURM_JOB_ID" 2>/dev/null | sed -n 's/^ *Command=\([^ ]*\).*/\1/p' | head -n 1) || true
SLURM_DIR=${SLURM_DIR:-$(dirname "${SCRIPT:-${SLURM_SUBMIT_DIR:-$PWD}/deploy/slurm/learner.sbatch}")}
if [ ! -f "$SLURM_DIR/actors.sbatch" ]; then
    echo "learner.sbatch: error: no $SLURM_DIR/actors.sbatch; set SLURM_DIR to the folder that holds it" >&2
    exit 2
fi

# dataset.json is written last by nav-dataset build: a half-built folder (a killed first job) is built again.
[ -f "$DATA/dataset.json" ] || nav-dataset build --out "$DATA" --preset paper --jobs "$CPUS"
if [ "$REQUEUE" = 1 ]; then scontrol requeue "$SLURM_JOB_ID"; exit 0; fi
mkdir -p "$RUN_DIR"       # the evaluator watches it from the start; the learner fills it

# The actors learn the router address from NAVFLEET_CONNECT (sbatch --export passes it to every array task).
# A requeued job submits a new array: the old one was told to stop when the learner stopped.
sbatch --array=0-$((ACTOR_NODES - 1)) --export="ALL,NAVFLEET_CONNECT=$ROUTER,NAVFLEET_RUN=$NAVFLEET_RUN" \
    "$SLURM_DIR/actors.sbatch"

# The evaluator: every checkpoint once, in order, on the unseen pairs (a second process on this node; after a
# requeue it continues from RUN_DIR/eval/state-*.json).
NAVFLEET_CONNECT=$ROUTER nav-eval --dataset "$DATA" --split unseen_pairs --watch "$RUN_DIR" \
    --workers "$EVAL_WORKERS" --no-progress &
EVAL=$!

nav-learner --service.endpoint "tcp/0.0.0.0:$PORT" --service.out "$RUN_DIR" --service.resume auto \
    --episode_file "$DATA/train/train.json.gz" --total_env_steps 100000000 --device cuda \
    --torch_threads "$LEARNER_THREADS" --service.checkpoint_every 50 --service.min_workers 1 \
    --no-progress --log_every 10 &
LEARNER=$!

# `wait` returns early (> 128) when a trapped signal arrives: wait again until the learner has really exited.
set +e
wait "$LEARNER"; CODE=$?
while kill -0 "$LEARNER" 2>/dev/null; do wait "$LEARNER"; CODE=$?; done
set -e

# The evaluator finishes the checkpoint at hand on SIGTERM and records it; nothing is lost.
kill -TERM "$EVAL" 2>/dev/null || true
wait "$EVAL" || true
if [ "$REQUEUE" = 1 ]; then
    scontrol requeue "$SLURM_JOB_ID"
    exit 0
fi
# The learner is done: evaluate what is left (from the state file on; --exit-when-idle 0 ends once every
# checkpoint has a result), instead of guessing how long that takes.
nav-eval --dataset "$DATA" --split unseen_pairs --watch "$RUN_DIR" --workers "$EVAL_WORKERS" --no-progress \
    --exit-when-idle 0
exit "$CODE"
