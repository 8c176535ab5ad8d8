"""Skill memories and the SQLite motion library (standard library only).

* :class:`~dmpkit.memory.skill.SkillMemory`: associative skill memory (Pastor et al. 2013),
  the mean and variance of sensor signals over the phase, online z-scores and failure events,
  the expected wrench for :class:`~dmpkit.couplings.ForceFeedback`;
* :class:`~dmpkit.memory.library.Library`: primitives with metadata and skill memories in one
  SQLite file, safe under concurrent writers; :class:`~dmpkit.memory.library.LibraryBusyError`
  when another process keeps it locked for longer than it waits.
"""

from .library import Entry, Library, LibraryBusyError, LoadReport
from .skill import AnomalyEvent, Monitor, SkillMemory

__all__ = [
    "Library",
    "Entry",
    "LoadReport",
    "LibraryBusyError",
    "SkillMemory",
    "Monitor",
    "AnomalyEvent",
]
