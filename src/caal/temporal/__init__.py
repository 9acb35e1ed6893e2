"""Time over a drive: ego-motion between scans, tracks over labeled instances, refinement of the labels.

A layer above the per-frame methods: it reads frames and their per-frame labels and writes through
:mod:`caal.io`, so that labeling a single frame stays what it is.
"""
