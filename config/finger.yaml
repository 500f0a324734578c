# Shared by every node of the stack: the five-bar geometry (seed 000, eqs 5-7).
# Lengths in m, angles in rad, positions in the finger's base frame (x along
# the wall, y towards it; origin at joint 1).
/**:
  ros__parameters:
    geometry:
      l1: 0.050          # [m] link 1, joint 1 to joint 2
      l2: 0.070          # [m] link 2, joint 2 to the fingertip
      l3: 0.050          # [m] link 3, joint 3 to joint 4
      l4: 0.040          # [m] link 4, joint 4 to joint 5
      l5: 0.030          # [m] outer part of link 2, joint 5 to the fingertip (l5 < l2)
      base3_x: 0.030     # [m] joint 3 position in the base frame
      base3_y: 0.0       # [m]
      left_elbow: 1      # assembly mode of the left chain: +1 or -1 (sign of sin(theta2))
      right_elbow: -1    # assembly mode of the right chain: +1 or -1 (sign of sin(theta4))
