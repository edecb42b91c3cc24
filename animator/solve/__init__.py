"""From a fitted 2-D shape to basic-action weights: expression database, bounded least squares, filters, 2-D and pose-aware solvers, rotations and the camera."""
