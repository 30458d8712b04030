# csfilter: the live dashboard and the REST API on one port.
#   docker build -t csfilter .
#   docker run --rm -p 8000:8000 csfilter      # then open http://localhost:8000/
# Limits and workers are set with CSFILTER_* variables (see README), e.g. -e CSFILTER_WORKERS=2.
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache

RUN groupadd --gid 10001 csfilter \
    && useradd --create-home --uid 10001 --gid 10001 --shell /usr/sbin/nologin csfilter

WORKDIR /app
COPY --chown=10001:10001 . /app
# Editable, as in development: static/ is served from the source tree next to the package.
RUN pip install -e .

# Not root: the user csfilter (numeric, so any runtime can resolve it).
USER 10001:10001
# Compile the numba kernels once at build time (about 20 s) into NUMBA_CACHE_DIR, so the first
# page load and the REST workers start from the cache.
RUN csfilter run --quiet --trials 2 --out /tmp/warm.json && rm /tmp/warm.json
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/schema', timeout=4)"]
CMD ["csfilter", "serve", "--host", "0.0.0.0", "--port", "8000"]
