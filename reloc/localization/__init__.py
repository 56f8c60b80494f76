"""Localization over sequences: the pipeline (sequence -> samples -> filter -> metrics), sources, experiments."""
