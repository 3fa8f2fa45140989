# One image for every visionmesh service.
FROM python:3.11-slim AS base

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VISIONMESH_CACHE=/opt/visionmesh/cache

# Dependencies first: code changes rebuild only the layers below.
WORKDIR /app
COPY pyproject.toml README.md ./
RUN mkdir -p shared services bench && touch shared/__init__.py services/__init__.py bench/__init__.py \
    && pip install . && pip uninstall -y visionmesh

COPY shared ./shared
COPY services ./services
COPY bench ./bench
RUN pip install --no-deps .

# Assets are fetched at build time and checked against their sha256 pins (shared/assets.py).
# Build with --build-arg FETCH_ASSETS=0 to mount them from a volume at /assets instead.
ARG FETCH_ASSETS=1
RUN if [ "$FETCH_ASSETS" = 1 ]; then \
      python -c "from shared import assets; assets.resolve('yolox_nano'); assets.resolve('demo_video')"; \
    fi

RUN useradd --system --uid 10001 --home-dir /var/lib/visionmesh --create-home visionmesh \
    && mkdir -p /var/lib/visionmesh/events && chown -R visionmesh /var/lib/visionmesh
USER visionmesh
EXPOSE 8080
ENTRYPOINT ["visionmesh"]
CMD ["--help"]
