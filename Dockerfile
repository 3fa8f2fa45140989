# One image for every visionmesh service: docker run visionmesh:0.1.0 camera|detector|tracker|monitor ...
# BASE_IMAGE: any image with Python 3.11+ and pip on PATH (where python:3.11-slim has them) and
# useradd; tests/deploy/docker_base.py builds such a stand-in from Debian packages for machines
# that cannot pull.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VISIONMESH_ASSETS=/assets

# A fixed uid and gid (10001), so volumes and /dev/shm segments have one owner in every container.
RUN groupadd --system --gid 10001 visionmesh \
    && useradd --system --uid 10001 --gid 10001 --home-dir /var/lib/visionmesh --create-home visionmesh \
    && mkdir -p /var/lib/visionmesh/events /assets && chown -R 10001:10001 /var/lib/visionmesh

# Dependencies first, from pyproject.toml alone (empty stand-ins for the packages and the
# README), so that neither code nor docs changes reinstall them.
WORKDIR /app
COPY pyproject.toml ./
RUN mkdir -p shared services bench && touch shared/__init__.py services/__init__.py bench/__init__.py README.md \
    && pip install ".[all]" && pip uninstall -y visionmesh && rm -rf /app/*

# Assets are fetched at build time and checked against their sha256 pins (shared/assets.py),
# into /assets, laid out as an assets folder (models/, videos/). Only assets.py (the pins) and
# what it imports are copied in first, so other code changes do not fetch again.
# --build-arg FETCH_ASSETS=0 leaves /assets empty: mount a folder there (ASSETS_DIR in compose).
ARG FETCH_ASSETS=1
COPY shared/__init__.py shared/settings.py shared/assets.py ./shared/
RUN if [ "$FETCH_ASSETS" = 1 ]; then \
      VISIONMESH_ASSETS= VISIONMESH_CACHE=/assets python -c \
        "from shared import assets; [print(assets.resolve(name)) for name in assets.ASSETS]"; \
    fi

COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
COPY bench ./bench
RUN pip install --no-deps . && rm -rf build *.egg-info

USER 10001:10001
WORKDIR /var/lib/visionmesh
EXPOSE 8080
ENTRYPOINT ["visionmesh"]
CMD ["--help"]
