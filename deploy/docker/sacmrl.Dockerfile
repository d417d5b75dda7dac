# sacmrl images, one multi-stage file; pick one with --target (docker-compose.yml does):
#   scheduler       sacmrl-scheduler                     (Debian slim, no libtorch)
#   rollout-worker  sacmrl-rollout-worker                (Debian slim, no libtorch)
#   learner         sacmrl-learner and the sacmrl CLI    (Debian slim + libtorch's CPU libraries)
# Build context: the repository root (see .dockerignore). The base images come from a registry
# or, where none can be reached, from scripts/docker-base-images.sh; this file is the same
# either way. The legacy builder and BuildKit both build it (no BuildKit-only syntax).
ARG RUST_IMAGE=rust:1.95-slim-bookworm
ARG DEBIAN_IMAGE=debian:bookworm-slim

# ---- builder: compiles every service binary once; the three images copy from it ----
FROM ${RUST_IMAGE} AS builder
RUN apt-get update \
 && apt-get install -y --no-install-recommends g++ python3 python3-venv pkg-config fonts-dejavu-core \
 && rm -rf /var/lib/apt/lists/*
# libtorch comes inside PyPI's torch wheel (tch 0.26 wants 2.13.0). --no-deps leaves out the
# CUDA wheels (about 4 GB); the CUDA libraries of torch itself are removed so that tch links the
# CPU build only (a GPU learner image is a separate build with the full wheel set). The CPU
# library still needs two small CUDA wheels, the runtime and the profiling interface (CUPTI), at
# the versions torch's own requirement `cuda-toolkit[...]` pins; they load without a GPU.
ARG TORCH_VERSION=2.13.0
ARG CUDA_TOOLKIT_VERSION=13.0.3
RUN python3 -m venv /opt/torch-venv \
 && /opt/torch-venv/bin/pip install --no-cache-dir --progress-bar off --no-deps "torch==${TORCH_VERSION}" \
 && /opt/torch-venv/bin/pip install --no-cache-dir --progress-bar off "cuda-toolkit[cudart,cupti]==${CUDA_TOOLKIT_VERSION}" \
 && torch_dir=$(/opt/torch-venv/bin/python -c "import pathlib, importlib.util as u; print(pathlib.Path(u.find_spec('torch').origin).parent)") \
 && rm -f "$torch_dir"/lib/libtorch_cuda*.so "$torch_dir"/lib/libc10_cuda.so "$torch_dir"/lib/libcaffe2_nvrtc.so \
          "$torch_dir"/lib/libtorch_nvshmem.so "$torch_dir"/lib/libtorch_python.so \
 && ln -s "$torch_dir" /opt/libtorch
WORKDIR /src
COPY . .
# .cargo/config.toml points LIBTORCH at ./.libtorch, as scripts/setup.sh does on a host.
# The `image` profile is release without LTO: most of a learner's time is in libtorch anyway.
# The no-libtorch check reads only the library names in ldd's first column: the load addresses
# are random hex, and one that contains "c10" once failed the build.
ARG CARGO_PROFILE=image
RUN ln -sfn /opt/libtorch .libtorch \
 && cargo build --locked --profile "${CARGO_PROFILE}" \
      -p sacmrl -p sacmrl-scheduler-svc -p sacmrl-learner-svc -p sacmrl-rollout-worker --bins \
 && mkdir -p /out/bin /out/libtorch \
 && cp "target/${CARGO_PROFILE}/sacmrl" "target/${CARGO_PROFILE}/sacmrl-scheduler" \
       "target/${CARGO_PROFILE}/sacmrl-learner" "target/${CARGO_PROFILE}/sacmrl-rollout-worker" /out/bin/ \
 && for lib in $(LD_LIBRARY_PATH=/opt/libtorch/lib ldd /out/bin/sacmrl-learner | awk '$3 ~ /^\/opt\// {print $3}'); do \
      cp -L "$lib" /out/libtorch/; \
    done \
 && for bin in /out/bin/*; do \
      if LD_LIBRARY_PATH=/out/libtorch ldd "$bin" | grep 'not found'; then echo "$bin: missing libraries" >&2; exit 1; fi; \
    done \
 && for bin in sacmrl-rollout-worker sacmrl-scheduler; do \
      if ldd "/out/bin/$bin" | awk '{print $1}' | grep -E '^lib(torch|c10)'; then echo "$bin links libtorch" >&2; exit 1; fi; \
    done \
 && ls -la /out/bin /out/libtorch \
 && rm -rf target

# ---- runtime base: Debian slim, an unprivileged user, the shipped configs ----
FROM ${DEBIAN_IMAGE} AS runtime
RUN groupadd --system --gid 10001 sacmrl \
 && useradd --system --uid 10001 --gid sacmrl --home-dir /var/lib/sacmrl --create-home sacmrl
COPY configs /etc/sacmrl
# Mount points made here, owned by the service user, so that fresh named volumes inherit that.
RUN mkdir -p /var/lib/sacmrl/run /tmp/iceoryx2 && chown sacmrl:sacmrl /var/lib/sacmrl/run /tmp/iceoryx2
ENV RUST_LOG=info
WORKDIR /var/lib/sacmrl
USER sacmrl

# ---- scheduler: the CEM task distribution and leases (gRPC 50051, metrics 9101) ----
FROM runtime AS scheduler
COPY --from=builder /out/bin/sacmrl-scheduler /usr/local/bin/
RUN sacmrl-scheduler --version
EXPOSE 50051 9101
ENTRYPOINT ["sacmrl-scheduler"]
CMD ["--config", "/etc/sacmrl/cluster.toml", "--listen", "0.0.0.0:50051", \
     "--state-file", "/var/lib/sacmrl/scheduler-state.json", "--metrics-listen", "0.0.0.0:9101"]

# ---- rollout-worker: simulator + pure-Rust policy, no libtorch (metrics 9103) ----
FROM runtime AS rollout-worker
COPY --from=builder /out/bin/sacmrl-rollout-worker /usr/local/bin/
RUN sacmrl-rollout-worker --version
EXPOSE 9103
ENTRYPOINT ["sacmrl-rollout-worker"]
CMD ["--scheduler", "http://scheduler:50051", "--learner", "http://learner:50052", \
     "--transport", "grpc", "--metrics-listen", "0.0.0.0:9103"]

# ---- learner: tch training, policy snapshots, Act (gRPC 50052, metrics 9102) ----
# libtorch's CPU libraries: what `ldd` says the learner needs.
FROM runtime AS learner
COPY --from=builder /out/libtorch/ /opt/libtorch/lib/
ENV LD_LIBRARY_PATH=/opt/libtorch/lib
COPY --from=builder /out/bin/sacmrl-learner /out/bin/sacmrl /usr/local/bin/
# The one font the figures use (training curves, path diagrams): 0.7 MB, no fontconfig needed.
COPY --from=builder /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf /usr/share/fonts/truetype/dejavu/
RUN sacmrl-learner --version && sacmrl --version
EXPOSE 50052 9102
ENTRYPOINT ["sacmrl-learner"]
CMD ["--config", "/etc/sacmrl/cluster.toml", "--out", "/var/lib/sacmrl/run", "--listen", "0.0.0.0:50052", \
     "--scheduler", "http://scheduler:50051", "--metrics-listen", "0.0.0.0:9102"]
