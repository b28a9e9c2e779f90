"""The extrusion calibration on the embedded simulator: the strips printed on the calibration
plate (:func:`plate_station`), scanned and fitted (:func:`calibrate_on_sim`), and what is
checked before it prints (:func:`check_simulated`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from crackfill import resources
from crackfill.errors import CrackfillError
from crackfill.sim.station import SimStation, station_specimen
from crackfill.strips import (CalibrationRun, check_layout, pool_runs, run_strips, strip_layout,
                              surface_pose)

__all__ = ["plate_station", "calibrate_on_sim", "calibrated_model", "check_simulated",
           "PLATE_MARGIN", "CALIBRATION_STREAM"]


def plate_station(station):
    """The station with its specimen replaced by the calibration plate at the surface pose
    (``[calibration] plate``, default the shipped ``calibration_plate``): what the simulator
    prints the strips on. A clog set for the fill (``[sim] starve_*``) is not the plate's."""
    plate = station.calibration.plate
    if plate is None:
        plate = resources.find_shipped("calibration_plate", resources.specimens_dir(),
                                       "specimen")
    specimen = dataclasses.replace(station.specimen, file=Path(plate).resolve(), inline=None,
                                   T_base_specimen=surface_pose(station))
    sim = (None if station.sim is None
           else {k: v for k, v in station.sim.items() if not k.startswith("starve_")})
    return dataclasses.replace(station, specimen=specimen, sim=sim)


def calibrate_on_sim(station, *, seed: int = 0, speeds: Sequence[float] | None = None,
                     progress: Callable[[str], None] | None = None) -> CalibrationRun:
    """:func:`run_strips` on the embedded simulator, on the calibration plate.

    The glue the command line and the workflow call (with :func:`check_simulated`); the
    plate's simulator draws everything from ``default_rng([seed, CALIBRATION_STREAM])``: not
    the stream a fill run of the same seed draws from (``default_rng(seed)``), whose flow
    would otherwise be the calibration's own. ``[calibration] runs`` > 1 runs the program
    that many times, run ``k`` on a clean plate from ``[seed, CALIBRATION_STREAM, k]``, and
    pools them (:func:`crackfill.strips.pool_runs`).
    """
    plate = _plate_checked(station, speeds)   # run_strips checks the rest (check_layout)
    source = f"crackfill calibrate: simulated {station.name}, seed {seed}"
    n = station.calibration.runs
    runs = []
    for k in range(n):
        # run k > 0 on a clean plate of its own, with streams of its own
        stream = [seed, CALIBRATION_STREAM] + ([k] if k else [])
        if n > 1 and progress is not None:
            progress(f"run {k + 1} of {n} ([calibration] runs):")
        sim = SimStation(plate, rng=np.random.default_rng(stream))
        runs.append(run_strips(plate, sim, speeds, progress=progress, source=source))
    return runs[0] if n == 1 else pool_runs(runs, source=source + f", {n} runs pooled")


def calibrated_model(station, *, seed: int = 0, speeds: Sequence[float] | None = None):
    """The extrusion model :func:`calibrate_on_sim` gives, kept in the user's cache
    (:func:`crackfill.sim.cache.disk_cached`, keyed by what it prints on, the plate station
    (:func:`plate_station`: the station with the plate for its specimen and no clog), the
    plate's file, the speeds and the seed): a second run of a station, or a run of another
    specimen on it, skips the calibration (three runs of 4-6 s on the default station)."""
    from crackfill.sim.cache import disk_cached

    plate = plate_station(station)
    inputs = (plate, Path(plate.specimen.file).read_bytes(),
              None if speeds is None else tuple(speeds), int(seed))
    return disk_cached("calibration", inputs,
                       lambda: calibrate_on_sim(station, seed=seed, speeds=speeds).model)


def check_simulated(station, speeds: Sequence[float] | None = None):
    """What :func:`calibrate_on_sim` checks before it prints: every strip on the flat of the
    calibration plate (:func:`plate_station`), clear of its edges and grooves, then
    :func:`check_layout`. Returns the plate station the simulated run prints on."""
    plate = _plate_checked(station, speeds)
    check_layout(plate, speeds)
    return plate


def _plate_checked(station, speeds):
    plate = plate_station(station)
    _check_on_plate(plate, station_specimen(plate), strip_layout(plate, speeds))
    return plate


#: The second word of the calibration simulator's seed (:func:`calibrate_on_sim`).
CALIBRATION_STREAM = 1

#: Room (m) a strip needs on each side on the plate: half of a 6 mm/s bead.
PLATE_MARGIN = 0.020


def _check_on_plate(station, specimen, strips) -> None:
    """Every strip lies on the plate's flat top face, PLATE_MARGIN clear of its edges and of
    its grooves (the specimen frame is the surface frame)."""
    cfg = station.calibration
    half = specimen.size[:2] / 2
    x = np.linspace(-0.5 * cfg.strip_length, 0.5 * cfg.strip_length, 61)
    for strip in strips:
        P = np.column_stack([x, np.full_like(x, strip.offset)])
        where = (f"{station.source or station.name}: [calibration]: {strip.label} at y = "
                 f"{strip.offset * 1e3:g} mm on the plate {specimen.name!r}")
        if np.any(np.abs(P) > half - PLATE_MARGIN):
            raise CrackfillError(
                f"{where} comes within {PLATE_MARGIN * 1e3:g} mm of the plate's edge (the plate "
                f"is {2 * half[0] * 1e3:g} x {2 * half[1] * 1e3:g} mm): lower strip_spacing_mm, "
                "strip_length_mm or the number of speeds, or give a larger plate")
        crack, s, _, distance = specimen.nearest(P)
        for c, si, d in zip(crack, s, distance):
            if c >= 0 and d - 0.5 * float(specimen.width(int(c), si)) < PLATE_MARGIN:
                raise CrackfillError(
                    f"{where} comes within {PLATE_MARGIN * 1e3:g} mm of the plate's groove "
                    f"{specimen.spec.cracks[int(c)].id!r}: move the layout (surface_pose) or "
                    "lower strip_spacing_mm")
