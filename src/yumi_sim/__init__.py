"""The simulated YuMi cell: pybullet world, EGM controller emulation, CAN grippers, PhoXi."""
