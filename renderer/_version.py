"""The renderer's version, recorded in every manifest (bump when a clip's pixels change)."""

__version__ = "0.1.0"
