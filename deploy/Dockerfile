# syntax=docker/dockerfile:1
# The vtt image: every role (router, replay, learner, actor) runs from it, `vtt` is the
# entrypoint. Build from the repository root:
#   docker build -f deploy/Dockerfile -t vtt-slac:cpu .                          # CPU (default)
#   docker build -f deploy/Dockerfile --build-arg VARIANT=cuda -t vtt-slac:cuda .  # CUDA learner
# The CUDA variant differs only in the torch wheel (its CUDA libraries come with it as pip
# packages); the GPU driver comes from the host (NVIDIA container toolkit / device plugin).
# deploy/Dockerfile.dockerignore keeps .venv, runs/ and caches out of the context.

ARG PYTHON_VERSION=3.11

FROM python:${PYTHON_VERSION}-slim-bookworm AS build
ARG VARIANT=cpu
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_CPU=https://download.pytorch.org/whl/cpu
ARG TORCH_INDEX_CUDA=https://download.pytorch.org/whl/cu128
# a compiler in case pybullet has no wheel for this platform
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential \
 && rm -rf /var/lib/apt/lists/*
RUN python -m venv /opt/vtt
ENV PATH=/opt/vtt/bin:$PATH PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN case "$VARIANT" in \
      cpu) index="$TORCH_INDEX_CPU" ;; \
      cuda) index="$TORCH_INDEX_CUDA" ;; \
      *) echo "VARIANT must be cpu or cuda, got $VARIANT" >&2; exit 1 ;; \
    esac \
 && pip install --index-url "$index" "torch==${TORCH_VERSION}"
WORKDIR /src
COPY pyproject.toml README.md ./
COPY vtt vtt
COPY proto proto
COPY services services
COPY bench bench
RUN pip install . && vtt --help > /dev/null

FROM python:${PYTHON_VERSION}-slim-bookworm
ARG VARIANT=cpu
# EGL/GL for pybullet's hardware renderer on GPU nodes (the tiny renderer needs neither)
RUN if [ "$VARIANT" = cuda ]; then \
      apt-get update && apt-get install -y --no-install-recommends libegl1 libgl1 \
      && rm -rf /var/lib/apt/lists/*; \
    fi
COPY --from=build /opt/vtt /opt/vtt
COPY deploy/docker/vtt-actor /usr/local/bin/vtt-actor
COPY deploy /app/deploy
RUN useradd --uid 10001 --create-home vtt \
 && mkdir -p /data /runs /keys && chown vtt:vtt /data /runs /keys
ENV PATH=/opt/vtt/bin:$PATH PYTHONUNBUFFERED=1 OMP_NUM_THREADS=1 VTT_VARIANT=${VARIANT}
ENV NVIDIA_VISIBLE_DEVICES=all NVIDIA_DRIVER_CAPABILITIES=compute,utility
WORKDIR /app
USER vtt
# 7447: Zenoh (router); 9100: Prometheus /metrics (every other role, --metrics-port 9100)
EXPOSE 7447 9100
VOLUME ["/data", "/runs"]
ENTRYPOINT ["vtt"]
CMD ["--help"]
