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
    # /readyz: unauthenticated, 200 once the database is reachable and at the code's schema
    # (tests/test_docker_compose.py runs this command against a real server).
    healthcheck:
      test: ["CMD", "python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/readyz' % os.environ['WIMUCAL_PORT'], timeout=2)"]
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
      WIMUCAL_SERVER: http://server:8000
      AGENT_DATA_DIR: /var/lib/wimucal/agent
      SIM_PORTS: /tmp/sim.json
      SIM_TIME_SCALE: "10"   # the simulated table runs 10x faster than real time
    # The simulator prints its pty paths as one JSON line; the agent opens them like hardware.
    command:
      - sh
      - -c
      - |
        wimucal simulate --time-scale "$$SIM_TIME_SCALE" > "$$SIM_PORTS" &
        while [ ! -s "$$SIM_PORTS" ]; do sleep 0.2; done
        TURNTABLE=$$(python -c "import json, sys; print(json.load(open(sys.argv[1]))['turntable'])" "$$SIM_PORTS")
        BASE=$$(python -c "import json, sys; print(json.load(open(sys.argv[1]))['base_station'])" "$$SIM_PORTS")
        exec wimucal agent --station-name sim-station \
          --turntable "$$TURNTABLE" --base-station "$$BASE" --data-dir "$$AGENT_DATA_DIR"
    volumes:
      - station-data:/var/lib/wimucal

volumes:
  db-data:
  server-data:
  station-data:
