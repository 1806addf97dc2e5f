# The mission-planner service: `docker build -t uav-planner . && docker run -p 8000:8000 -e GCS_API_KEY_HASHES='["sha256:..."]' uav-planner`
# (`gcs serve --new-key` prints a key and its hash). Binding 0.0.0.0 requires API keys; data lives in /data.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

RUN useradd --create-home --uid 10001 --user-group gcs \
    && mkdir -p /data && chown gcs:gcs /data

WORKDIR /app
COPY pyproject.toml README.md ./
COPY planner ./planner
COPY gcs ./gcs
COPY sitl_mocks ./sitl_mocks
COPY configs ./configs
RUN pip install .

USER gcs
ENV GCS_HOST=0.0.0.0 \
    GCS_PORT=8000 \
    DATABASE_URL=sqlite:////data/gcs.sqlite3 \
    GCS_PATH_DB_DIR=/data/pathdb
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD python -c "import os, sys, urllib.request; url = f'http://127.0.0.1:{os.environ.get(\"GCS_PORT\", \"8000\")}/healthz'; sys.exit(urllib.request.urlopen(url, timeout=4).status != 200)"

CMD ["gcs", "serve"]
