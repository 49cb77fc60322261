# bopah: the HTTP service in a container.
#   docker build -f docker/Dockerfile -t bopah .
#   docker run -p 8080:8080 -v bopah-data:/data --name bopah bopah
#   docker exec bopah bopah keys create --tenant my-team     # prints an API key, once
# The data directory (SQLite database, payload files, the keys' server secret) is the volume
# /data. The image serves with API keys (BOPAH_AUTH=keys): it listens on every interface.
#
# Build arguments, for machines without an image registry or where containers cannot run
# (scripts/podman-image.sh uses them):
#   BUILD=prebuilt BOPAH_BINARY=PATH  take a host-built binary (a path in the build context)
#                                     instead of compiling in a rust image;
#   RUNTIME=prepared BASE=IMAGE       run on a local base image that already has the packages,
#                                     the user bopah (uid 10001) and /data (no RUN step at all);
#                                     the default, RUNTIME=debian, installs them on
#                                     debian:bookworm-slim.
ARG BUILD=source
ARG RUNTIME=debian
ARG BASE=debian:bookworm-slim

# --- build from source -----------------------------------------------------
FROM rust:1.95-slim-bookworm AS build-source
WORKDIR /src
# Dependencies first, so that a source change does not rebuild them.
COPY Cargo.toml Cargo.lock ./
COPY crates crates
RUN mkdir src && echo 'fn main() {}' > src/main.rs && touch src/lib.rs \
    && cargo build --release --locked --bin bopah \
    && rm -rf src
COPY src src
COPY migrations migrations
COPY openapi openapi
RUN touch src/main.rs src/lib.rs && cargo build --release --locked --bin bopah

# --- or take a host-built binary ------------------------------------------
FROM scratch AS build-prebuilt
ARG BOPAH_BINARY=target/release/bopah
COPY ${BOPAH_BINARY} /src/target/release/bopah

FROM build-${BUILD} AS build

# --- runtime on Debian's slim image ---------------------------------------
FROM debian:bookworm-slim AS runtime-debian
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates fonts-dejavu-core \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home /data bopah \
    && mkdir /data && chown bopah /data

# --- or on a prepared local base ------------------------------------------
FROM ${BASE} AS runtime-prepared

# --- run -----------------------------------------------------------------
FROM runtime-${RUNTIME}
COPY --from=build /src/target/release/bopah /usr/local/bin/bopah
USER 10001
VOLUME /data
ENV BOPAH_LISTEN=0.0.0.0:8080 \
    BOPAH_DATA_DIR=/data \
    BOPAH_AUTH=keys \
    BOPAH_LOG=info
EXPOSE 8080
# SIGTERM (docker stop) shuts down gracefully: running jobs are requeued.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/bopah"]
CMD ["serve"]
