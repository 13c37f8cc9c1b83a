# Robots at rest in the paper's room: for bench bring-up, device conformance against external
# clients and sensor-noise checks (every scan of a static scene sees the same geometry).
name: bench-static
description: "Robots at rest in the paper room (bring-up and sensor checks)"
physics: {rate_hz: 240, solver_iterations: 50, ground_truth_hz: 120}
room:
  width: 6.0
  length: 7.0
  wall_height: 1.0
  wall_thickness: 0.1
  obstacles:
    - {x: 3.0, y: 3.5, size_x: 1.4, size_y: 0.3, height: 1.0}   # partition: the mutual-visibility gaps
landmarks:                                                       # known static cylinders L_k
  - {id: 1, x: 1.0, y: 1.0, diameter: 0.2}
  - {id: 2, x: 5.0, y: 1.2, diameter: 0.2}
  - {id: 3, x: 4.9, y: 6.0, diameter: 0.2}
  - {id: 4, x: 1.1, y: 5.9, diameter: 0.2}
lidar:
  mode: Sensitivity          # what the host should request; the A2M8's typical mode
  scan_hz: 10.0
  range_sigma: 0.02          # σ_d [m]
  angle_sigma_deg: 2.0       # σ_φ: one bearing error per revolution
  beam_angle_sigma_deg: 0.0  # independent per-beam bearing jitter
  min_range: 0.15
  max_range: 12.0
  dropout: 0.01
robots:
  - name: robot1
    chassis: {length: 0.36, width: 0.24, height: 0.10, mass: 6.0}
    wheels: {diameter: 0.125, track: 0.34, width: 0.028, left_scale: 1.004, right_scale: 0.996, track_scale: 1.01}
    traction: {lateral_friction: 0.8, max_torque: 1.57, slip_sigma: 0.02}
    encoders: {transport: md49, counts_per_rev: 980, md49_baudrate: 38400, rate_hz: 6.0}
    lidar: {x: 0.08, y: 0.0, z: 0.30, yaw: 0.0, baudrate: 115200}
  - name: robot2
    chassis: {length: 0.36, width: 0.24, height: 0.10, mass: 6.0}
    wheels: {diameter: 0.125, track: 0.34, width: 0.028, left_scale: 0.995, right_scale: 1.003, track_scale: 0.99}
    traction: {lateral_friction: 0.8, max_torque: 1.57, slip_sigma: 0.02}
    encoders: {transport: md49, counts_per_rev: 980, md49_baudrate: 38400, rate_hz: 6.0}
    target: {diameter: 0.12, height: 0.45, x: 0.0, y: 0.0}   # the dynamic landmark
protocol: {trials: 1, steps: 60, step: 0.1, seed: 0}
trials:
  - initial: {robot1: [1.5, 2.0, 0.0], robot2: [4.0, 2.0, 3.1416]}
