"""The generalisation view: several demonstrations of a task, their GMR model in 3D, refitted live."""
