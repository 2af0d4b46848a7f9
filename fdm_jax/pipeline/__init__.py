"""The reproduce pipeline: one frozen config per scale with its protocol (`config`), resumable stages that
record their commit (`stages`), every stage from collection to scoring (`reproduce`) and the results page
generated from its JSON (`page`).

May import: every layer below the command line (core ... train and eval): it composes them.
"""
