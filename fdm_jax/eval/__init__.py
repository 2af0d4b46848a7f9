"""Evaluation of trained models: metrics, plots and the report.

May import: core, terrain, robots, sim, data, models. Never plan or train.
"""
