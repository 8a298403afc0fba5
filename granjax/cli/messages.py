"""The command line's refusals: one line on stderr, exit 2, no usage dump, and library
messages put in the command line's terms."""
from __future__ import annotations

import argparse


class UsageError(Exception):
    pass


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def refuse(cmd, message):
    raise UsageError(f"granjax {cmd}: {message}")


# Library messages name Python arguments; the command line says its options instead.
_CLI_TERMS = (
    (r"Use a smaller dt or dt=None for the automatic rule", "Use a smaller --dt, or leave --dt out"),
    (r"Use dtype='float64' \(or allow_coarse_float32=True to run anyway\)", "Use --dtype float64"),
    (r"a smaller dt \(or the automatic rule\)", "a smaller --dt (or leaving it out)"),
    (r"The last good state \(step \d+\) is attached as \.state; (\w)", lambda m: m.group(1).upper()),
    (r"; make_scene\(fault_overlap=\.\.\.\) relaxes the limit", ""),
    (r"dt=None", "no --dt"),
    (r"n_grains", "--grains"),
    (r"run with snapshots \(granjax\.run\(\.\.\., snapshot_every_chunk=True\) or granjax run --snapshots\)",
     "run it with granjax run --snapshots"),
)


def cli_terms(message) -> str:
    """A library message in the command line's terms, on one line."""
    import re

    message = " ".join(str(message).split())
    for pattern, replacement in _CLI_TERMS:
        message = re.sub(pattern, replacement, message)
    return message
