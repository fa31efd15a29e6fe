# The image of every node of a cluster run (head, rollout workers, learner): the project and exactly the
# pinned packages of the set-up command (pyproject.toml), torch first and alone as scripts/setup.sh does.
#
#   docker build -f deploy/Dockerfile -t sosmarl:0.1.0 .
#   docker build -f deploy/Dockerfile --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cu128 -t sosmarl:0.1.0-cuda .
#
# TORCH_INDEX picks the build of torch 2.13.0: the CPU build (the set-up command's) by default, a CUDA build
# for the learner's GPU nodes. Everything else is the same on every node.
FROM python:3.11-slim-bookworm

ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ENV PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 NUMBA_CACHE_DIR=/tmp/numba-cache

# wget: KubeRay's health probes call it inside the pods.
RUN apt-get update -q && apt-get install -y -q --no-install-recommends wget && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/sosmarl
RUN pip install --upgrade pip && pip install --index-url "$TORCH_INDEX" torch==2.13.0
COPY pyproject.toml README.md ./
COPY common ./common
COPY env_server ./env_server
COPY learner ./learner
COPY actors ./actors
COPY protos ./protos
COPY runstore ./runstore
COPY serving ./serving
COPY sosmarl ./sosmarl
COPY configs ./configs
COPY deploy ./deploy
RUN pip install -e . && python -c "import torch, ray, redis, sosmarl; print('torch', torch.__version__, 'ray', ray.__version__)"

# Ray's GCS listens on 6380 in the launcher config (6379 is Redis's); KubeRay sets its own ports.
EXPOSE 8265 9100 8270
CMD ["python", "-m", "sosmarl", "--help"]
