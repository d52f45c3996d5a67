# One image for the three SIL processes (flight, autopilot, logger).
# Build from the repository root:  docker build -f docker/Dockerfile -t qpsil .
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 MAVLINK20=1 PIP_NO_CACHE_DIR=1
WORKDIR /opt/qpsil
COPY pyproject.toml README.md ./
COPY sil ./sil
COPY autopilot ./autopilot
COPY sysid ./sysid
COPY tuner ./tuner
COPY qpsil ./qpsil
RUN pip install . && useradd --create-home qpsil && mkdir -p /logs && chown qpsil /logs
USER qpsil
VOLUME ["/logs"]
ENTRYPOINT ["python", "-m"]
