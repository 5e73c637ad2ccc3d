# The SIS service on CPU. Build from the repository root:
#   docker build -f docker/Dockerfile -t sis .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    SIS_DATA_DIR=/var/lib/sis SIS_HOST=0.0.0.0 SIS_PORT=8000 OMP_WAIT_POLICY=PASSIVE

RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 libegl1 libgl1-mesa-dri \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/sis
COPY pyproject.toml README.md ./
COPY service ./service
COPY robot_client ./robot_client
COPY sis_contract ./sis_contract
COPY migrations ./migrations
COPY models ./models
# the service extra: the detectors run on onnxruntime, no torch; the migrations and models
# are installed inside the package (service.migrations, service.models)
RUN pip install '.[service]'

RUN useradd --system --home /var/lib/sis sis && mkdir -p /var/lib/sis && chown sis /var/lib/sis
USER sis
VOLUME /var/lib/sis
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz').status == 200 else 1)"
# Listening beyond loopback needs SIS_API_KEYS (the service refuses otherwise).
CMD ["sis", "serve"]
