"""Detectors: where a frame's instances come from (masks, files, segmenters)."""
