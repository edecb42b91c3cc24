"""Measured claims: speed, accuracy and peers side by side. Each benchmark prints one JSON line last."""
