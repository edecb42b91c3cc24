"""The head rig: basic actions, head meshes and their blendshapes, landmark vertices, OBJ/target files, mesh topology and curvature."""
