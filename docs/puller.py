#!/usr/bin/env python3
"""Example puller: copy wimucal's calibration export into a PostgreSQL table (docs/export.md).

    pip install httpx "psycopg[binary]"
    wimucal token create production-puller      # on the server; prints the token once
    WIMUCAL_API_TOKEN=wmc_... python puller.py --api http://wimucal.lab:8000 \
        --dsn postgresql://prod@db/production

Each page's rows and the cursor that follows them are written in one transaction, so a crash
or a failed request at any point repeats nothing and misses nothing: the next run resumes from
the last committed cursor. A record is upserted by calibration_id, so a later rejection of an
approved calibration updates its row. Run it from cron as often as you like.
"""
from __future__ import annotations

import argparse
import os
import re
import sys

import httpx
import psycopg

COLUMNS = {  # export field -> PostgreSQL type
    "calibration_id": "bigint PRIMARY KEY", "record_id": "bigint NOT NULL",
    "event": "text NOT NULL", "reviewed_at": "timestamptz", "reviewer": "text",
    "comment": "text", "device_serial": "text NOT NULL", "device_model": "text",
    "channel": "text NOT NULL", "unit": "text", "role": "text", "version": "integer",
    "method": "text", "threshold": "double precision", "algorithm_version": "text",
    "sensitivity": "double precision", "sensitivity_stderr": "double precision",
    "zero_offset_lsb": "double precision", "zero_offset_stderr": "double precision",
    "range_min": "double precision", "range_max": "double precision",
    "nonlinearity_pct_fs": "double precision", "asymmetry_pct": "double precision",
    "calibrated_at": "timestamptz", "run_id": "bigint", "run_kind": "text",
    "run_created_at": "timestamptz", "station": "text", "profile": "text",
    "orientation": "text", "radius_m": "double precision",
}


def ensure_tables(connection: psycopg.Connection, table: str) -> None:
    columns = ", ".join(f"{name} {kind}" for name, kind in COLUMNS.items())
    connection.execute(f"CREATE TABLE IF NOT EXISTS {table} ({columns})")
    connection.execute("CREATE TABLE IF NOT EXISTS wimucal_export_state "
                       "(source text PRIMARY KEY, cursor text NOT NULL)")


def stored_cursor(connection: psycopg.Connection, source: str) -> str | None:
    row = connection.execute("SELECT cursor FROM wimucal_export_state WHERE source = %s",
                             (source,)).fetchone()
    return row[0] if row else None


def upsert_page(connection: psycopg.Connection, table: str, source: str,
                records: list[dict], next_cursor: str) -> None:
    names = list(COLUMNS)
    updates = ", ".join(f"{n} = EXCLUDED.{n}" for n in names if n != "calibration_id")
    sql = (f"INSERT INTO {table} ({', '.join(names)}) VALUES "
           f"({', '.join(['%s'] * len(names))}) ON CONFLICT (calibration_id) DO UPDATE SET "
           f"{updates} WHERE {table}.record_id < EXCLUDED.record_id")
    with connection.transaction():
        with connection.cursor() as cursor:
            cursor.executemany(sql, [[r[n] for n in names] for r in records])
        connection.execute("INSERT INTO wimucal_export_state (source, cursor) VALUES (%s, %s) "
                           "ON CONFLICT (source) DO UPDATE SET cursor = EXCLUDED.cursor",
                           (source, next_cursor))


def pull(api: str, dsn: str, token: str, table: str = "wimucal_calibrations",
         limit: int = 500) -> int:
    """Pull every new record with a read-only API token; returns how many were upserted."""
    if not re.fullmatch(r"[a-z_][a-z0-9_]{0,62}", table):
        raise ValueError(f"table {table!r}: expected a lower-case SQL identifier")
    total = 0
    with psycopg.connect(dsn, autocommit=True) as connection, \
            httpx.Client(base_url=api, timeout=30,
                         headers={"Authorization": f"Bearer {token}"}) as client:
        ensure_tables(connection, table)
        cursor = stored_cursor(connection, api)
        while True:
            params = {"limit": limit, **({"since": cursor} if cursor else {})}
            response = client.get("/api/v1/export/calibrations", params=params)
            response.raise_for_status()
            page = response.json()
            if not page["records"]:
                return total
            upsert_page(connection, table, api, page["records"], page["next_cursor"])
            total += len(page["records"])
            cursor = page["next_cursor"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--api", required=True, help="wimucal server, e.g. http://host:8000")
    parser.add_argument("--dsn", required=True, help="PostgreSQL connection string")
    parser.add_argument("--table", default="wimucal_calibrations")
    args = parser.parse_args(argv)
    # From the environment, not a flag: a flag's value shows in every `ps` listing.
    token = os.environ.get("WIMUCAL_API_TOKEN")
    if not token:
        parser.error("set WIMUCAL_API_TOKEN to a token from `wimucal token create`")
    count = pull(args.api, args.dsn, token, args.table)
    print(f"{count} records upserted into {args.table}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
