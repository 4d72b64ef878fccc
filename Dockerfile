# rigidswarm: one image for every process of a swarm (router, designer, orchestrator/recorder,
# agents); docker-compose.yml (or `rigidswarm compose SCENARIO`) picks the command per service.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY agent agent
COPY designer designer
COPY orchestrator orchestrator
COPY wire wire
COPY model model
COPY rigidswarm rigidswarm
COPY examples examples
RUN pip install ".[all]" \
 && useradd --create-home --uid 1000 swarm \
 && mkdir -p /runs && chown swarm /runs
USER swarm
VOLUME ["/runs"]
# the Zenoh router's port (python -m rigidswarm.wire.router --listen tcp/0.0.0.0:7447)
EXPOSE 7447
CMD ["rigidswarm", "--help"]
