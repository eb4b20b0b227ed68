"""HTML pages (participant survey, researcher dashboard) and clip media."""
