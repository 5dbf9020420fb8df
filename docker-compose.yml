# A broker and one bridge. `docker compose up`, then open http://localhost:8765/ and publish WAV
# bytes to eca/<agent>/utterance/<id>/wav on localhost:1883.
services:
  mosquitto:
    image: eclipse-mosquitto:2
    ports:
      - "1883:1883"
      - "9001:9001"
    volumes:
      - ./deploy/mosquitto.conf:/mosquitto/config/mosquitto.conf:ro
      - mosquitto-data:/mosquitto/data
    restart: unless-stopped

  emomorph:
    build: .
    command: ["emomorph", "serve", "--broker", "mqtt://mosquitto:1883", "--http", "0.0.0.0:8765"]
    ports:
      - "8765:8765"
    depends_on:
      - mosquitto
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8765/healthz"]
      interval: 10s
      timeout: 3s
      retries: 5
      start_period: 20s
    restart: unless-stopped

volumes:
  mosquitto-data:
