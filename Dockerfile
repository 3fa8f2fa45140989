# One image for every visionmesh service: docker run visionmesh:0.1.0 camera|detector|tracker|monitor ...
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VISIONMESH_ASSETS=/assets

RUN useradd --system --uid 10001 --home-dir /var/lib/visionmesh --create-home visionmesh \
    && mkdir -p /var/lib/visionmesh/events /assets && chown -R visionmesh /var/lib/visionmesh

# Dependencies first, from pyproject.toml alone (empty stand-ins for the packages and the
# README), so that neither code nor docs changes reinstall them.
WORKDIR /app
COPY pyproject.toml ./
RUN mkdir -p shared services bench && touch shared/__init__.py services/__init__.py bench/__init__.py README.md \
    && pip install . && pip uninstall -y visionmesh && rm -rf /app/*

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

USER visionmesh
WORKDIR /var/lib/visionmesh
EXPOSE 8080
ENTRYPOINT ["visionmesh"]
CMD ["--help"]
