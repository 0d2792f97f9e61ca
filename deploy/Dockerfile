# navfleet, installed exactly as the README's set-up does (a venv, torch pinned first, then the project).
#   docker build -f deploy/Dockerfile -t navfleet .
#   docker run --rm navfleet nav-actor --help
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libgomp1 && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/navfleet
COPY . .
RUN python3 -m venv .venv && . .venv/bin/activate && pip install --no-cache-dir torch==2.13.0 \
    && pip install --no-cache-dir -e '.[test]'
ENV PATH=/opt/navfleet/.venv/bin:$PATH \
    OMP_WAIT_POLICY=PASSIVE
# Every process reads the router address and run id from the environment (deploy/k8s/*.yaml set them):
#   NAVFLEET_CONNECT, NAVFLEET_RUN, NAVFLEET_ZENOH_CONFIG (nav_common/cli/env.py)
EXPOSE 7447
CMD ["nav-train", "--help"]
