# Shared by every node of the stack: the five-bar geometry (seed 000, eqs 5-7)
# and the wall experiment of seed 000 section 5.
# Lengths in m, angles in rad, positions in the finger's base frame (x along
# the wall, y towards it; origin at joint 1).
#
# Working mode (finger_control.kinematics): left_elbow = sign(sin theta2),
# right_elbow = sign(sin theta4), coupler = sign(sin theta5). The values below
# give a convex loop joint 1-2-5-4-3 with both elbows bent outwards. This
# geometry was chosen (search over links of 20-100 mm) so that the wall
# experiment below is realisable with every joint stiffness >= k_min along the
# whole slide while cond(d(x,y)/d(theta1,theta3)) stays <= 3.6 in a band of
# +-5 mm in x and -3..+9 mm in y around it (max_condition = 20: 5.5-fold
# margin); no geometry with the right elbow folded in towards the left chain
# met those conditions for K = diag(5000, 500) N/m.
/**:
  ros__parameters:
    geometry:
      l1: 0.065          # [m] link 1, joint 1 to joint 2
      l2: 0.060          # [m] link 2, joint 2 to the fingertip
      l3: 0.025          # [m] link 3, joint 3 to joint 4
      l4: 0.080          # [m] link 4, joint 4 to joint 5
      l5: 0.035          # [m] outer part of link 2, joint 5 to the fingertip (l5 < l2)
      base3_x: 0.045     # [m] joint 3 position in the base frame
      base3_y: 0.015     # [m]
      left_elbow: -1     # assembly mode of the left chain: +1 or -1 (sign of sin(theta2))
      right_elbow: 1     # assembly mode of the right chain: +1 or -1 (sign of sin(theta4))
      coupler: -1        # assembly (forward-kinematics) branch: +1 or -1 (sign of sin(theta5))
      max_condition: 20.0  # [-] poses with cond(d(x,y)/d(theta1,theta3)) above this count as singular
    experiment:
      wall_y: 0.090      # [m] the wall occupies y >= wall_y; the finger presses in +y
      x_start: -0.035    # [m] fingertip x where the slide along the wall starts
      x_end: -0.003      # [m] fingertip x where it ends (|x_end - x_start| >= 0.030)
      samples: 9         # [-] table rows along the slide (>= 2)
      k_xx: 5000.0       # [N/m] desired stiffness along the wall (stiff, position-controlled)
      k_xy: 0.0          # [N/m]
      k_yy: 500.0        # [N/m] desired stiffness into the wall (compliant, force by stiffness)
      force: 3.0         # [N] desired normal force; commanded penetration force / k_yy = 6 mm
      k_min: 0.1         # [N*m/rad] lowest admissible joint stiffness (all four joints)
      k_max: 100.0       # [N*m/rad] highest admissible joint stiffness
      weights: [1.0, 1.0, 1.0, 1.0]  # [-] diagonal of W in eq 40 (joints 1, 3, 4, 5)
      fixed_point_tol: 1.0e-9   # [N*m] torque change that ends the k <-> tau iteration
      fixed_point_max_iter: 100  # [-] iteration limit of that fixed point
