"""Radar auto-labeling: projection/association, refinement (OTPF, ITPC), pipeline."""
