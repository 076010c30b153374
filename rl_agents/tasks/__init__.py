"""Tasks: one module each, documenting its reward, termination and success metric; `base` holds what they share."""
