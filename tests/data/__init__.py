"""Tests of racbf.data."""
