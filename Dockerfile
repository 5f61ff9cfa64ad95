# khfarm in a container: build with the Rust toolchain, run on a slim Debian with Mesa's
# Vulkan drivers (lavapipe on CPU nodes; a GPU node's driver is mounted by its runtime).
#   docker build -t khfarm:latest .
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked && cp target/release/khfarm /usr/local/bin/khfarm

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends mesa-vulkan-drivers libvulkan1 ca-certificates \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /usr/local/bin/khfarm /usr/local/bin/khfarm
ENTRYPOINT []
CMD ["khfarm", "--help"]
