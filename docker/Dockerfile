# A lab-server image: builds hedpf, fetches the pinned ONNX Runtime and FFmpeg (for video
# uploads) at build time, and serves on 0.0.0.0:8080 (set HEDPF_API_KEYS: without keys
# hedpf refuses a public address).
FROM rust:1.95-bookworm AS build
RUN apt-get update && apt-get install -y --no-install-recommends python3 python3-pip && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cargo build --release --locked && target/release/hedpf setup \
    && cp .ort/libonnxruntime.so.1.31.1 .ffmpeg/ffmpeg-7.0.2 target/release/

FROM debian:bookworm-slim
RUN useradd --system --home /var/lib/hedpf hedpf && mkdir -p /var/lib/hedpf && chown hedpf /var/lib/hedpf
COPY --from=build /src/target/release/hedpf /src/target/release/libonnxruntime.so.1.31.1 \
    /src/target/release/ffmpeg-7.0.2 /usr/local/bin/
USER hedpf
ENV HEDPF_BIND=0.0.0.0:8080 HEDPF_DATA_DIR=/var/lib/hedpf ORT_DYLIB_PATH=/usr/local/bin/libonnxruntime.so.1.31.1
VOLUME /var/lib/hedpf
EXPOSE 8080
CMD ["hedpf", "serve"]
