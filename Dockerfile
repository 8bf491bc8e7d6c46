# One image for the server and the simulated station: the same code, different commands.
FROM python:3.11-slim
# Debian's Chromium prints the calibration certificates to PDF (app/pages/pdf.py).
RUN apt-get update && apt-get install -y --no-install-recommends chromium \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /srv/wimucal
COPY pyproject.toml README.md alembic.ini ./
COPY agent ./agent
COPY app ./app
COPY migrations ./migrations
COPY static ./static
COPY templates ./templates
# Editable: the server finds alembic.ini, migrations/ and static/ beside the app package.
RUN pip install --no-cache-dir -e .
# The server's SQLite file (when no PostgreSQL URL is given) and the agent's spool live here.
VOLUME /var/lib/wimucal
ENV WIMUCAL_DATA_DIR=/var/lib/wimucal WIMUCAL_HOST=0.0.0.0 WIMUCAL_PORT=8000
EXPOSE 8000
CMD ["wimucal", "serve"]
