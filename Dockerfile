# HULA service: the bundled policies, the session database in the /data volume; no torch (serving
# never imports it: training is `pip install 'hula-service[train]'`, outside this image).
#
#   docker build -t hula .
#   docker run -d -p 8000:8000 -e HULA_API_KEYS=KEY1,KEY2 -v hula-data:/data hula
#
# `hula serve` refuses a non-loopback address without API keys, so HULA_API_KEYS must be set
# (comma-separated). Other settings come from HULA_* variables as well: HULA_PORT (the
# HEALTHCHECK follows it), HULA_WORKERS, HULA_LOG_LEVEL, HULA_SESSION_TTL_S, HULA_POLICIES_DIR.
#
# The dependencies: the versions pinned in constraints/image.txt (refresh it with
# `bash scripts/lock.sh`). Needs BuildKit or buildah.

FROM python:3.11-slim-bookworm

LABEL org.opencontainers.image.title="hula" \
      org.opencontainers.image.description="HULA service: robots that learn when to ask a human for help" \
      org.opencontainers.image.licenses="MIT"

ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    HULA_DATA_DIR=/data \
    HULA_PORT=8000

# The dependencies, exactly the versions pinned in constraints/image.txt (bash scripts/lock.sh
# makes it from pyproject.toml), in a layer of their own that stays cached while the code changes.
RUN --mount=type=bind,source=constraints/image.txt,target=/tmp/image.txt \
    python3 -m venv /opt/venv \
    && pip install --no-cache-dir -r /tmp/image.txt

# The three distributions (hula-envs, hula-client, hula-service with its bundled policies in
# hula_service/bundled, package data): the build stops here if no policy was installed.
# --no-deps: the rest is in already, and pip check fails the build if the lock missed one.
COPY pyproject.toml setup.py MANIFEST.in README.m[d] LICENSE /tmp/src/
COPY build_backend/ /tmp/src/build_backend/
COPY hula_service/ /tmp/src/hula_service/
COPY envs/ /tmp/src/envs/
COPY clients/ /tmp/src/clients/
RUN pip install --no-cache-dir --no-deps /tmp/src/envs /tmp/src/clients /tmp/src \
    && rm -rf /tmp/src \
    && pip check \
    && python -c "import importlib.resources as r, sys; sys.exit(not any((r.files('hula_service') / 'bundled').glob('*/policy.json')) and 'no bundled policies were installed')"

RUN groupadd --gid 10001 hula \
    && useradd --no-log-init --uid 10001 --gid 10001 --create-home --home-dir /home/hula \
        --shell /usr/sbin/nologin hula \
    && mkdir /data \
    && chown 10001:10001 /data

USER 10001:10001
WORKDIR /home/hula
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('HULA_PORT', '8000'), timeout=4)"]

CMD ["hula", "serve", "--host", "0.0.0.0"]
