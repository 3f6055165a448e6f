"""The paper's case studies as config dataclasses and run functions."""
