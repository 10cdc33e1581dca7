# PlugWatch service image.
#   docker build -t plugwatch .
#   docker run -p 8000:8000 -e PLUGWATCH_SECRET_KEY=... -v plugwatch-data:/data plugwatch
# The default command applies the database migrations, then serves on 0.0.0.0:8000.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore

WORKDIR /app

# The build context is filtered by .dockerignore (no .venv, .git, tests, caches or data):
# pyproject.toml, README.md, model/, service/, adapters/, migrations/ and, when present,
# alembic.ini are what the install and `plugwatch db upgrade` need.
COPY . /app

RUN pip install --no-cache-dir . \
    && rm -rf build ./*.egg-info

# Unprivileged runtime user; /data is created owned by it so a fresh named volume inherits
# that ownership.
RUN groupadd --system plugwatch \
    && useradd --system --gid plugwatch --home-dir /app --no-create-home \
       --shell /usr/sbin/nologin plugwatch \
    && mkdir -p /data \
    && chown plugwatch:plugwatch /data

ENV PLUGWATCH_DATA_DIR=/data
VOLUME /data

USER plugwatch

EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; r = urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4); sys.exit(0 if r.status == 200 else 1)"]

CMD ["sh", "-c", "plugwatch db upgrade && plugwatch serve --host 0.0.0.0 --port 8000"]
