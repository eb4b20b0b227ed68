"""The renderer's version, recorded in every manifest (bump when a clip's pixels change)."""

__version__ = "0.2.0"  # 0.2: the legible framing (study scale, pinned target, windscreens)
