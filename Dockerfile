# hagil-service: the gRPC server (CPU only), with /metrics on 9464. Build: `docker build -t hagil-service .`
# Mirrors scripts/install.sh: torch from the CPU wheel index (never the multi-GB CUDA build), the
# pins of constraints.txt, and exactly one OpenCV (opencv-python-headless) in the end.
FROM python:3.11-slim-bookworm

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# MediaPipe's native library (libmediapipe.so) links against libEGL and libGLESv2, even on the CPU
RUN apt-get update \
    && apt-get install -y --no-install-recommends libegl1 libgles2 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app

# torch first, from the CPU index, in its own layer (the version is the one constraints.txt pins)
COPY constraints.txt ./
RUN pip install --index-url https://download.pytorch.org/whl/cpu \
        "torch==$(sed -n 's/^torch==//p' constraints.txt)"

COPY pyproject.toml README.md ./
COPY hagil_service ./hagil_service
COPY plugins ./plugins
COPY clients ./clients
COPY protos ./protos
# then the project; one consistent OpenCV: drop the GUI/contrib builds mediapipe's metadata asks for
RUN pip install -c constraints.txt . \
    && (pip uninstall -y opencv-contrib-python opencv-python || true) \
    && pip install --force-reinstall --no-deps \
        "opencv-python-headless==$(python -c 'import importlib.metadata as m; print(m.version("opencv-python-headless"))')" \
    && python -c "import cv2, torch, mediapipe, hagil_service; print('torch', torch.__version__, 'cv2', cv2.__version__)"

RUN useradd --create-home --uid 10001 hagil && mkdir -p /data && chown hagil /data
USER hagil
VOLUME ["/data"]

# Listening on 0.0.0.0 needs authentication: one bearer token (predict + teach), read from $HAGIL_TOKEN
# at start-up (`docker run -e HAGIL_TOKEN=...`); override HAGIL_SECURITY__TOKENS for more tokens / roles.
ENV HAGIL_SERVER__HOST=0.0.0.0 \
    HAGIL_SERVER__PORT=50051 \
    HAGIL_STORAGE__DATA_DIR=/data \
    HAGIL_OBSERVABILITY__METRICS_PORT=9464 \
    HAGIL_SECURITY__TOKENS='[{"name": "default", "token_env": "HAGIL_TOKEN", "roles": ["predict", "teach"]}]'

EXPOSE 50051 9464
HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import grpc, sys; from grpc_health.v1 import health_pb2 as h, health_pb2_grpc as g; r = g.HealthStub(grpc.insecure_channel('127.0.0.1:50051')).Check(h.HealthCheckRequest(), timeout=4); sys.exit(r.status != h.HealthCheckResponse.SERVING)"]

# `hagil serve` drains in-flight calls and training on SIGTERM (docker stop)
STOPSIGNAL SIGTERM
CMD ["hagil", "serve"]
