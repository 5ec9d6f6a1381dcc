"""Shared test set-up: the project root on sys.path is given by the editable install."""
from __future__ import annotations
