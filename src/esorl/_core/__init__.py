"""The paper's blocks (Fig. 1): saturation, plant, ESO, basis, learning laws, control law, CARE
reference.
"""
