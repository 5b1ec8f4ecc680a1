# syntax=docker/dockerfile:1
# The pounce image for a Ray cluster, by hand or on Kubernetes through KubeRay (deploy/manifest.py):
# the same pins as deploy/setup (constraints.txt), Ray's extra, and JAX for CPUs or NVIDIA cards.
#   docker build --build-arg VARIANT=cpu  -t pounce:cpu  .
#   docker build --build-arg VARIANT=cuda -t pounce:cuda .   (the CUDA libraries come as pinned
#                                                              wheels; the host gives only the driver)
# The checkout lives at /opt/pounce, the same path on every node, as deploy/ray_league.py asks.
ARG PYTHON_IMAGE=python:3.11.7-slim-bookworm
FROM ${PYTHON_IMAGE}

ARG VARIANT=cuda
# openssl: deploy/certs.py makes the credentials; iproute2: `ss` for checking listeners.
RUN apt-get update \
 && apt-get install -y --no-install-recommends openssl iproute2 \
 && rm -rf /var/lib/apt/lists/*

RUN useradd --create-home --uid 1000 pounce
WORKDIR /opt/pounce
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PYTHONUNBUFFERED=1

# Dependencies first (their layer survives code changes), pinned exactly as deploy/setup pins them.
COPY pyproject.toml constraints.txt README.md ./
COPY deploy/setup deploy/setup
COPY services/__init__.py services/__init__.py
COPY sim/__init__.py sim/__init__.py
COPY deploy/__init__.py deploy/__init__.py
RUN case "$VARIANT" in \
      cpu) extras=cluster ;; \
      cuda) extras=cluster,cuda ;; \
      *) echo "VARIANT must be cpu or cuda, got '$VARIANT'" >&2; exit 1 ;; \
    esac \
 && python -m pip install -c constraints.txt setuptools wheel \
 && python -m pip install -c constraints.txt --no-build-isolation -e ".[$extras]"

# The code (editable install: deploy/ finds the profiles, assets and services beside it).
COPY assets assets
COPY sim sim
COPY services services
COPY deploy deploy
COPY benchmarks benchmarks
RUN mkdir -p runs .jax_cache && chown -R pounce:pounce runs .jax_cache
ENV POUNCE_IMAGE_VARIANT=${VARIANT}
USER pounce
CMD ["pounce", "--help"]
