"""orbit: from orbital elements to the passes a ground station sees.

Public API:
    load_elements, parse_tle, Satellite, Catalogue, ClassicalElements, bundled_elements_path
    SGP4Propagator, J2Propagator, propagator_for, Propagator
    Station, HorizonMask, LookAngles, station_from_text, PRESET_STATIONS
    find_passes, Pass, look_angles
    to_seconds, from_seconds, as_datetime64, isoformat      (UTC time helpers)
    ElementsError, TLEError, OMMError, PropagationWarning, StaleElementsWarning
"""

from .elements import (Catalogue, ClassicalElements, Satellite, bundled_elements_path, load_elements, parse_tle,
                       parse_tle_text)
from .errors import ElementsError, OMMError, PropagationWarning, StaleElementsWarning, TLEError
from .passes import Pass, find_passes, look_angles
from .propagators import J2Propagator, Propagator, SGP4Propagator, TemeStates, propagate_many, propagator_for
from .station import PRESET_STATIONS, HorizonMask, LookAngles, Station, station_from_text
from .timescale import as_datetime64, from_seconds, isoformat, to_seconds

__all__ = ["Catalogue", "ClassicalElements", "Satellite", "bundled_elements_path", "load_elements", "parse_tle",
           "parse_tle_text", "ElementsError", "OMMError", "PropagationWarning", "StaleElementsWarning", "TLEError",
           "Pass", "find_passes", "look_angles", "J2Propagator", "Propagator", "SGP4Propagator", "TemeStates",
           "propagate_many", "propagator_for", "PRESET_STATIONS", "HorizonMask", "LookAngles", "Station",
           "station_from_text", "as_datetime64", "from_seconds", "isoformat", "to_seconds"]
