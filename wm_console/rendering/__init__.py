"""Rendering without Textual: occupancy grids as braille or ASCII text, images as half blocks."""
