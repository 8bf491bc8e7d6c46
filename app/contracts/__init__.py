"""The contracts every part of wimucal shares, and nothing else.

The agent, the server and the calibration engine depend on this package and never on each
other's insides (docs/architecture.md). It holds only the formats and the data they carry:

- `protocol`     the agent <-> server wire messages (docs/agent-protocol.md)
- `rundir`       the run-directory format, reader and writer (docs/run-directory.md)
- `channels`     the WIMU channel table: names, kinds, units, in sample order
- `orientation`  how a unit is mounted on the table
- `profiles`     the test profiles and their step tables (data only)
- `version`      the one software version string

No I/O beyond reading and writing those formats; numpy and pydantic are its only
dependencies (import-linter keeps it so).
"""
