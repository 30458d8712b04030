# csfilter: the live dashboard and the REST API on one port.
#   docker build -t csfilter .
#   docker run --rm -p 8000:8000 csfilter      # then open http://localhost:8000/
# Limits and workers are set with CSFILTER_* variables (see README), e.g. -e CSFILTER_WORKERS=2.
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    CSFILTER_CACHE_DIR=/var/cache/csfilter

# The compiled kernels' cache belongs to the user that runs the server (it can rebuild it if the
# CPU differs from the build machine's).
RUN groupadd --gid 10001 csfilter \
    && useradd --create-home --uid 10001 --gid 10001 --shell /usr/sbin/nologin csfilter \
    && mkdir -p /var/cache/csfilter && chown 10001:10001 /var/cache/csfilter

# Installed as a user installs it (not editable): the wheel holds the engine (csfilter), the app
# (csfilter_app) and the dashboard's files as its package data; the source is not kept.
COPY . /tmp/csfilter-src
RUN pip install /tmp/csfilter-src && rm -rf /tmp/csfilter-src
WORKDIR /home/csfilter

# Not root: the user csfilter (numeric, so any runtime can resolve it).
USER 10001:10001
# Compile the numba kernels once at build time into CSFILTER_CACHE_DIR (15-40 s), so the server,
# its workers and the first page load start from the verified cache.
RUN csfilter kernels
EXPOSE 8000
# Healthy once usable: the API answers 503 while the kernels compile or load.
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/schema', timeout=4)"]
CMD ["csfilter", "serve", "--host", "0.0.0.0", "--port", "8000"]
