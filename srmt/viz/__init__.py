"""Episode recordings and their pictures: animated SVG (no dependencies) and GIF (Pillow)."""
