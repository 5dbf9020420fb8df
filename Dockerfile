# emomorph bridge image: `docker compose up` with docker-compose.yml beside it.
FROM python:3.11-slim-bookworm

RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libsndfile1 \
    nodejs npm curl \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml constraints.txt README.md LICENSE ./
COPY schemas ./schemas
COPY predictor ./predictor
COPY morph_gpu ./morph_gpu
COPY agent_bridge ./agent_bridge
RUN pip install --no-cache-dir -c constraints.txt .

COPY viewer/package.json viewer/package-lock.json ./viewer/
RUN cd viewer && npm ci --omit=dev --no-audit --no-fund
COPY viewer ./viewer

RUN useradd --system --uid 10001 emomorph
# The default face is built once here, into a cache the bridge reads at start (0.3 s instead of
# seconds of numpy in every container); morph_gpu/face_cache.py keys it on the installed code.
ENV XDG_CACHE_HOME=/app/cache
RUN mkdir -p /app/cache && chown emomorph /app/cache
USER emomorph
RUN python -c "import morph_gpu; morph_gpu.default_face_glb()"
ENV EMOMORPH_HTTP_VIEWER_ROOT=/app/viewer
EXPOSE 8765
CMD ["emomorph", "serve", "--broker", "mqtt://mosquitto:1883", "--http", "0.0.0.0:8765"]
