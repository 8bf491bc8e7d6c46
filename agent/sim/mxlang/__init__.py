"""The simulated controller's program language: a subset of the MicroLYNX dialect.

`parse` turns one line into a statement (or refuses it with the controller's error code),
`memory` holds the program blocks entered with PGM and lists them, `executor` runs a program
against a machine (the simulated turntable) in simulated time. docs/simulator.md lists what is
interpreted and what is our choice where the manual is unknown to us.
"""
