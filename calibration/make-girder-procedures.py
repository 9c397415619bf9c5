#!/usr/bin/env python3
"""Writes the girder procedures (Sec. 5.8): each of the eight standard
configurations at 10, 20 and 30 m/s over the same spans, into procedures/. Each
is its standard procedure's stages with a longer hold and a [track] section.
Run it after changing a standard procedure; the root package's tests/girder.rs
checks that every girder file keeps its standard procedure's stages."""
import pathlib
import re

HERE = pathlib.Path(__file__).parent / "procedures"
CONFIGS = [f"{m}-{c}{f}" for m in ("six", "four") for c in ("decentralized", "centralized") for f in ("", "-flux")]
SPEEDS_M_S = (10, 20, 30)
SPANS = 12
SETTLE_SPANS = 2
START_S = 0.5          # into the hold, before the bogie moves
AFTER_S = 1.0          # the hold goes on this long after the run
PERIOD_M = 27.0        # girder.span_m + girder.column_rigid_length_m of the parameter file


def procedure(config: str, speed: int) -> str:
    text = (HERE / f"{config}.toml").read_text()
    body = text.split("\n", 1)[1]
    description = re.search(r'^description = "(.*)"$', body, re.M).group(1)
    what = description.split(": ", 1)[1]
    run_s = SPANS * PERIOD_M / speed
    hold_s = START_S + run_s + AFTER_S
    body = body.replace(
        f'description = "{description}"',
        f'description = "On the girder at {speed} m/s over {SPANS} spans (Sec. 5.8): {what}"',
    )
    body = re.sub(r"(\[hold\]\nduration_s = )[0-9.]+", lambda m: f"{m.group(1)}{hold_s:.1f}", body)
    track = (
        f"\n[track]                     # the bogie runs along the girder during the hold (ch. 5)\n"
        f"speed_m_s = {speed}.0\n"
        f"spans = {SPANS}\n"
        f"start_s = {START_S}               # into the hold\n"
        f"\n[ride_quality]              # measured once the bogie has passed this many spans\n"
        f"settle_spans = {SETTLE_SPANS}\n"
    )
    return f"# Girder procedure: {config} at {speed} m/s (written by ../make-girder-procedures.py).\n" + body + track


if __name__ == "__main__":
    for config in CONFIGS:
        for speed in SPEEDS_M_S:
            (HERE / f"girder-{speed}-{config}.toml").write_text(procedure(config, speed))
