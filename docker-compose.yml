# wimucal for one lab: two server replicas behind a load balancer, their PostgreSQL, and one
# simulated station (turntable + WIMU on ptys, with its agent, connected through the
# balancer). Replace the simulated station by `wimucal agent` on each lab PC.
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

  # Two replicas of the server on one PostgreSQL (app/services/replication.py joins their live
  # feeds and station commands by LISTEN/NOTIFY), behind a load balancer without sticky
  # sessions. server-b starts once server-a has migrated the schema.
  server-a: &server
    build: .
    image: wimucal:latest
    command: ["wimucal", "serve"]
    depends_on:
      db:
        condition: service_healthy
    environment: &server-environment
      WIMUCAL_ENVIRONMENT: production
      WIMUCAL_HOST: 0.0.0.0
      WIMUCAL_PORT: "8000"
      WIMUCAL_DATABASE_URL: postgresql+psycopg://wimucal:wimucal@db:5432/wimucal  # SITE
      WIMUCAL_DATA_DIR: /var/lib/wimucal
      WIMUCAL_MIGRATE_ON_START: "true"
      WIMUCAL_SECRET_KEY: change-me-to-a-long-random-value       # SITE (the same on every replica)
      WIMUCAL_STATION_TOKENS: '{"sim-station": "sim-station-token-change-me-0123456789abcdef"}'  # SITE
    volumes:
      - server-data:/var/lib/wimucal
    # /readyz: unauthenticated, 200 once the database is reachable and at the code's schema
    # (tests/test_docker_compose.py runs this command against a real server).
    healthcheck:
      test: ["CMD", "python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/readyz' % os.environ['WIMUCAL_PORT'], timeout=2)"]
      interval: 3s
      timeout: 3s
      retries: 40

  server-b:
    <<: *server
    depends_on:
      server-a:
        condition: service_healthy
    environment:
      <<: *server-environment
      WIMUCAL_MIGRATE_ON_START: "false"   # server-a migrates; b only checks the schema
    volumes:
      - server-b-data:/var/lib/wimucal

  # Any load balancer will do (no sticky sessions needed): deploy/proxy/Caddyfile.replicas
  # passes websockets and server-sent events through and takes out a replica whose /readyz
  # fails.
  lb:
    image: caddy:2
    command: ["caddy", "run", "--config", "/etc/caddy/Caddyfile", "--adapter", "caddyfile"]
    volumes:
      - ./deploy/proxy/Caddyfile.replicas:/etc/caddy/Caddyfile:ro
    depends_on:
      server-a:
        condition: service_healthy
    ports:
      - "8000:8000"                                              # SITE

  station:
    image: wimucal:latest
    depends_on:
      lb:
        condition: service_started
    environment:
      WIMUCAL_STATION_TOKEN: *station-token
      WIMUCAL_SERVER: http://lb:8000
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
  server-b-data:
  station-data:
