# navfleet, installed as the README's set-up does (a venv, torch pinned first, then the project), in two layers:
# the dependencies (from pyproject.toml alone, so editing the code does not reinstall torch), then the code.
#   docker build -f deploy/Dockerfile -t navfleet .                  # CPU torch: actors, evaluator (~0.2 GB)
#   docker build -f deploy/Dockerfile -t navfleet:gpu \
#       --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cu128 .   # CUDA torch: the learner
#   docker run --rm navfleet nav-actor --help
FROM python:3.11-slim
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
# Debian's security updates replace package versions, so a pinned libgomp1 would stop building.
# hadolint ignore=DL3008
RUN apt-get update && apt-get install -y --no-install-recommends libgomp1 && rm -rf /var/lib/apt/lists/*
RUN useradd --create-home --uid 1000 navfleet
WORKDIR /opt/navfleet
ENV PATH=/opt/navfleet/.venv/bin:$PATH \
    PIP_NO_CACHE_DIR=1 \
    OMP_WAIT_POLICY=PASSIVE
COPY pyproject.toml ./
RUN python3 -m venv .venv && . .venv/bin/activate && pip install --index-url "$TORCH_INDEX" "torch==$TORCH_VERSION" \
    && python3 -c "import tomllib; d = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
print('\n'.join(d['dependencies'] + d['optional-dependencies']['test']))" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt && rm /tmp/requirements.txt
COPY . .
RUN . .venv/bin/activate && pip install --no-deps -e '.[test]'
# Not root; runs/ and the like land in its home unless a volume is mounted (k8s: /runs).
USER 1000:1000
WORKDIR /home/navfleet
# Every process reads the router address and run id from the environment (deploy/k8s/*.yaml set them):
#   NAVFLEET_CONNECT, NAVFLEET_RUN, NAVFLEET_ZENOH_CONFIG (nav_common/cli/env.py)
EXPOSE 7447
CMD ["nav-train", "--help"]
