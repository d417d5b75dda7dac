# The local stand-in for the registry's rust:<X.Y>-slim-bookworm, made by
# scripts/docker-base-images.sh where no image can be pulled: Debian bookworm (debootstrapped),
# the host's Rust toolchain copied into the build context as toolchain/, gcc and libc6-dev, and
# the official image's layout (RUSTUP_HOME, CARGO_HOME, /usr/local/cargo/bin on PATH) so that
# deploy/docker/sacmrl.Dockerfile builds the same on either.
ARG DEBIAN_IMAGE=debian:bookworm-slim
FROM ${DEBIAN_IMAGE}
ARG RUST_VERSION
ENV RUSTUP_HOME=/usr/local/rustup \
    CARGO_HOME=/usr/local/cargo \
    PATH=/usr/local/cargo/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    RUST_VERSION=${RUST_VERSION}
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates gcc libc6-dev \
 && rm -rf /var/lib/apt/lists/*
COPY toolchain /usr/local/rustup/toolchains/${RUST_VERSION}-x86_64-unknown-linux-gnu
RUN mkdir -p /usr/local/cargo/bin \
 && for b in cargo rustc rustdoc; do \
      ln -s "/usr/local/rustup/toolchains/${RUST_VERSION}-x86_64-unknown-linux-gnu/bin/$b" /usr/local/cargo/bin/$b; \
    done \
 && cargo --version && rustc --version
LABEL org.sacmrl.local-base=true
