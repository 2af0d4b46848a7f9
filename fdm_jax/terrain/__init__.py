"""Seeded height-grid terrain: training and test worlds, spawn sampling."""
