"""famdq_sitl (folder `sitl/`): the simulated FAM-DQ behind the interfaces real hardware has.

Its physics is its own (MuJoCo); it never reuses the controller's simplified model.
"""
