"""Identification of the eight unknown parameters from driving data (paper §3.4) and model validation."""
