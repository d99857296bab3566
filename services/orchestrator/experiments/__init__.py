"""Experiments: the paper's two-stage protocol (searches, final evaluation, cross-over) as a resumable job."""
