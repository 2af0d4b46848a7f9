"""Evaluation of trained models: metrics, plots and the report.

May import: core, terrain, robots, sim, data, models, plan. Never train: train and
eval sit side by side at the top.
"""
