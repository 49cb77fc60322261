# bopah: the HTTP service in a container.
#   docker build -f docker/Dockerfile -t bopah .
#   docker run -p 8080:8080 -v bopah-data:/data --name bopah bopah
#   docker exec bopah bopah keys create --tenant my-team     # prints an API key, once
# The data directory (SQLite database, payload files, the keys' server secret) is the volume
# /data. The image serves with API keys (BOPAH_AUTH=keys): it listens on every interface.

# --- build ---------------------------------------------------------------
FROM rust:1.95-slim-bookworm AS build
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

# --- run -----------------------------------------------------------------
FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates fonts-dejavu-core \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home /data bopah \
    && mkdir /data && chown bopah /data
COPY --from=build /src/target/release/bopah /usr/local/bin/bopah
USER bopah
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
