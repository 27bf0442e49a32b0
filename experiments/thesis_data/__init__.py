"""The thesis' published numbers, transcribed for side-by-side comparison."""
