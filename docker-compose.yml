# wimucal for one lab: the server, its PostgreSQL, and one simulated station (turntable + WIMU
# on ptys, with its agent). Replace the simulated station by `wimucal agent` on each lab PC.
#   docker compose up --build      then open http://localhost:8000/docs
# Settings a site changes are marked SITE.
x-station-token: &station-token "sim-station-token-change-me-0123456789abcdef"  # SITE

services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: wimucal
      POSTGRES_PASSWORD: wimucal            # SITE
      POSTGRES_DB: wimucal
    volumes:
      - db-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U wimucal -d wimucal"]
      interval: 2s
      timeout: 3s
      retries: 30

  server:
    build: .
    image: wimucal:latest
    command: ["wimucal", "serve"]
    depends_on:
      db:
        condition: service_healthy
    environment:
      WIMUCAL_ENVIRONMENT: production
      WIMUCAL_HOST: 0.0.0.0
      WIMUCAL_PORT: "8000"                                       # SITE
      WIMUCAL_DATABASE_URL: postgresql+psycopg://wimucal:wimucal@db:5432/wimucal  # SITE
      WIMUCAL_DATA_DIR: /var/lib/wimucal
      WIMUCAL_MIGRATE_ON_START: "true"
      WIMUCAL_SECRET_KEY: change-me-to-a-long-random-value       # SITE
      WIMUCAL_STATION_TOKENS: '{"sim-station": "sim-station-token-change-me-0123456789abcdef"}'  # SITE
    ports:
      - "8000:8000"
    volumes:
      - server-data:/var/lib/wimucal
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/v1/profiles')"]
      interval: 3s
      timeout: 3s
      retries: 40

  station:
    image: wimucal:latest
    depends_on:
      server:
        condition: service_healthy
    environment:
      WIMUCAL_STATION_TOKEN: *station-token
      SIM_TIME_SCALE: "10"   # the simulated table runs 10x faster than real time
    # The simulator prints its pty paths as one JSON line; the agent opens them like hardware.
    command:
      - sh
      - -c
      - |
        wimucal simulate --time-scale "$$SIM_TIME_SCALE" > /tmp/sim.json &
        while [ ! -s /tmp/sim.json ]; do sleep 0.2; done
        TURNTABLE=$$(python -c "import json; print(json.load(open('/tmp/sim.json'))['turntable'])")
        BASE=$$(python -c "import json; print(json.load(open('/tmp/sim.json'))['base_station'])")
        exec wimucal agent --server http://server:8000 --station-name sim-station \
          --turntable "$$TURNTABLE" --base-station "$$BASE" --data-dir /var/lib/wimucal/agent
    volumes:
      - station-data:/var/lib/wimucal

volumes:
  db-data:
  server-data:
  station-data:
