# Electromagnetic-actuation (EMA) coil set: our documented default for a benchtop system around
# the vessel phantom (config/vessel_phantom.yaml). Loaded and checked by
# microrobot_control.actuation.coils.load_coils; field, gradient, allocation and heating follow from it.
#
# What it must do: hold a bias field B0 = 15 mT along +z of the vessel frame (it magnetises and
# orients the robot, m = +z) and, at the same time, produce any (m . grad) B = dB/dz =
# (dBx/dz, dBy/dz, dBz/dz) up to the robot's u_max = 0.0784 T/m per axis
# (config/robot.yaml: F_max / (V M)), anywhere in the workspace (the phantom's bounding box,
# about 10 x 9 x 6 mm, x 0.1-10.4 mm, y -3.0-5.8 mm, z 0.9-6.9 mm).
#
# Layout: eight individually driven air-core channels, the textbook combination of a 3-axis
# Helmholtz set and transverse-gradient (Golay) saddle coils, as in MRI gradient sets and in
# Helmholtz/Maxwell/saddle EMA systems:
#   z_top, z_bottom   z-axis loops at Helmholtz spacing. Driven equally: the uniform bias Bz;
#                     driven differentially: dBz/dz (anti-Helmholtz at spacing R: 0.86 mu0 N I/R^2).
#   x_pos, x_neg      x-axis loops at Helmholtz spacing: Bx (to null the other coils' stray Bx off
#                     centre) and, differentially, dBx/dx, i.e. dBz/dz = -dBx/dx / 2 for m = +z.
#   y_pos, y_neg      the same along y.
#   golay_x, golay_y  Golay saddle sets on a cylinder around z: dBz/dx = dBx/dz (resp. y), zero
#                     field at the centre. A circular loop cannot give these on its own axis.
# With m = +z the allocation matrix A = [b_k; G_k m] (6 x 8) has rank 6 (dBz/dz is reachable
# three ways), so the allocator takes the minimum-norm currents. Nesting (filament model): z pair
# R 80 mm, x pair 120 mm, y pair 150 mm, saddles on 35 and 45 mm cylinders; the closest
# conductors of two coils are 10 mm apart (the two saddle layers), loops >= 33 mm.
#
# Units and frame: lengths [m], resistance [Ohm], currents [A], thermal resistance [K/W], heat
# capacity [J/K], temperatures [C]. `center` is where the coil set's origin sits in the frame
# `vessel`; every winding position below is relative to it, axes parallel to the vessel frame.
#
# Winding types (magpylib current sources; `turns` of the coil multiply every winding):
#   loop:     radius, position [x, y, z], axis (unit normal; positive current circulates
#             right-handed about it) -> magpylib.current.Circle.
#   saddle:   on a cylinder of `radius` around the z axis: an arc at z[0] from phi - span/2 to
#             phi + span/2 (degrees), a straight side up to z[1], the arc at z[1] back, the other
#             side down; `segments` chords per arc (default 16: 7.5 degree chords, sagitta 0.2 %
#             of the radius) -> magpylib.current.Polyline.
#   polyline: vertices [[x, y, z], ...], closed (last = first) -> magpylib.current.Polyline.
#   sense:    +1 or -1 (default +1), multiplies the winding's current (e.g. opposite saddles).
#
# Electrical and thermal numbers are physics estimates, not measurements:
# - Resistance: copper, rho = 1.72e-8 Ohm m at 20 C, +0.393 %/K, quoted at 50 C (a warm coil; the
#   thermal model holds R constant, so this overestimates the heat of a cold coil). Wire: 1.63 mm
#   (AWG 14, 2.08 mm^2, 8.3 mOhm/m at 20 C) on the loops, 1.0 mm (0.785 mm^2, 21.9 mOhm/m) on the
#   saddles. Length = turns x perimeter of the filament modelled.
# - Heat capacity: copper mass x 385 J/(kg K) plus the bobbin (about 0.5 kg of aluminium, 900
#   J/(kg K), on the loops; a 0.3 kg polymer former, 1000 J/(kg K), under the saddles).
# - Thermal resistance coil -> ambient: 1 / (h A_surface), fan-cooled h ~ 15-20 W/(m^2 K) over
#   the winding's ~0.07-0.11 m^2 (loops); the saddles sit in the bore, poorly ventilated
#   (~2 K/W). Time constants R_th C are 19-24 min.
# - Current limit: the channel's linear amplifier (+-10 A / +-8 A / +-5 A class, 20-30 V); at the
#   limit each coil would settle above its maximum temperature, so the thermal derating, not the
#   amplifier, bounds long high-current runs.
# - Temperatures: 25 C room; full current below derate_start, linear derating to zero at
#   max_temperature (microrobot_control.actuation.thermal). Loops: 80 / 100 C (well under the enamel's
#   class-H 180 C; keeps the bench touch-safe). Saddles: 60 / 80 C, they line the bore that
#   holds the phantom.
# - Inductance (the current's slew limit, dI/dt <= (V - R |I|) / L, which the coil driver
#   enforces): loops by the thin-ring formula L = mu0 N^2 R (ln(8 R / a) - 2) with the winding's
#   bundle radius a ~ 12-16 mm: z pair 15 mH, x pair 14 mH, y pair 20 mH; each Golay set as four
#   series saddles of 100 turns, ~1.3-2 mH each: 6 and 8 mH. supply_voltage: the amplifier class
#   above (30 V for the 10 A channels, 24 V for 8 A, 20 V for 5 A). So a z coil slews at most
#   (30 - 1.4 x 4.45) / 0.015 = 1600 A/s at the bias current: 4.45 A from zero takes >= 3 ms.
# Not modelled: eddy currents, iron (all coils are air-core: the field is exactly linear in the
# currents), mutual inductance between channels.
#
# Per ampere at the workspace centre (computed with magpylib, see the coils.py docstring):
#   z_top/z_bottom  Bz 1.686 mT/A, dBz/dz +-0.0253 T/m/A -> 15 mT at 4.45 A per coil (27.7 W each)
#   x_pos/x_neg     Bx 0.749 mT/A, dBz/dz -+0.0037 T/m/A
#   y_pos/y_neg     By 0.600 mT/A, dBz/dz -+0.0024 T/m/A
#   golay_x         dBx/dz 0.0753 T/m/A, no field at the centre
#   golay_y         dBy/dz 0.0455 T/m/A, no field at the centre
# So 15 mT with u = (+-0.0784, +-0.0784, +-0.0784) T/m needs, anywhere in the workspace, at most
# 6.2 A on the z pair (62 % of its limit), 1.05 A on golay_x (21 %), 1.73 A on golay_y (35 %),
# 0.5 A on the x and y pairs, 83 W in all (bias alone: 55 W) (test/test_allocation.py). With the
# bias on, each axis alone reaches at least |dBx/dz| = 0.376 T/m (golay_x at 5 A),
# |dBy/dz| = 0.227 T/m (golay_y at 5 A) and |dBz/dz| = 0.275 T/m (z_top or z_bottom at 10 A)
# everywhere in the workspace: 2.9 u_max or more.
frame: vessel
# Centre of the phantom's bounding box (vessel.load_phantom(...).bounds()), so the workspace sits
# in the coils' most uniform region.
center: [5.225e-3, 1.375e-3, 3.9e-3]
coils:
  # z pair: R = 80 mm, 300 turns, Helmholtz spacing R (planes at z = +-40 mm).
  # Bias: B = (4/5)^1.5 mu0 N I / R = 3.37 mT/A for the pair -> 15 mT at 4.45 A.
  # Wire 300 x 2 pi 0.08 m = 151 m -> 1.25 Ohm at 20 C, 1.40 Ohm at 50 C; copper 2.81 kg.
  # C = 2.81 x 385 + 0.6 x 900 = 1620 J/K; R_th 0.8 K/W (surface ~0.07 m^2); tau ~ 22 min.
  # Bias alone: 27.7 W, settles at 25 + 22 = 47 C; at the 10 A limit (140 W) it would settle at
  # 137 C, so derating starts after ~14 min at full current.
  - name: z_top
    role: bias field Bz (with z_bottom), dBz/dz (against z_bottom)
    turns: 300
    resistance: 1.40
    current_limit: 10.0
    inductance: 0.015
    supply_voltage: 30.0
    thermal_resistance: 0.8
    heat_capacity: 1620.0
    ambient_temperature: 25.0
    max_temperature: 100.0
    derate_start: 80.0
    windings:
      - type: loop
        radius: 0.080
        position: [0.0, 0.0, 0.040]
        axis: [0.0, 0.0, 1.0]
  - name: z_bottom
    role: bias field Bz (with z_top), dBz/dz (against z_top)
    turns: 300
    resistance: 1.40
    current_limit: 10.0
    inductance: 0.015
    supply_voltage: 30.0
    thermal_resistance: 0.8
    heat_capacity: 1620.0
    ambient_temperature: 25.0
    max_temperature: 100.0
    derate_start: 80.0
    windings:
      - type: loop
        radius: 0.080
        position: [0.0, 0.0, -0.040]
        axis: [0.0, 0.0, 1.0]
  # x pair: R = 120 mm, 200 turns, planes at x = +-60 mm. Nested outside the z pair and inside
  # the y pair: as filaments the nearest rings of two pairs stay >= 33 mm apart, room for the
  # ~25-30 mm winding bundles.
  # Wire 200 x 2 pi 0.12 m = 151 m -> 1.25 Ohm at 20 C, 1.40 Ohm at 50 C; copper 2.81 kg.
  # C = 2.81 x 385 + 0.6 x 900 = 1620 J/K; R_th 0.7 K/W (surface ~0.09 m^2).
  - name: x_pos
    role: field Bx (with x_neg), dBx/dx (against x_neg) -> dBz/dz for m = +z
    turns: 200
    resistance: 1.40
    current_limit: 8.0
    inductance: 0.014
    supply_voltage: 24.0
    thermal_resistance: 0.7
    heat_capacity: 1620.0
    ambient_temperature: 25.0
    max_temperature: 100.0
    derate_start: 80.0
    windings:
      - type: loop
        radius: 0.120
        position: [0.060, 0.0, 0.0]
        axis: [1.0, 0.0, 0.0]
  - name: x_neg
    role: field Bx (with x_pos), dBx/dx (against x_pos) -> dBz/dz for m = +z
    turns: 200
    resistance: 1.40
    current_limit: 8.0
    inductance: 0.014
    supply_voltage: 24.0
    thermal_resistance: 0.7
    heat_capacity: 1620.0
    ambient_temperature: 25.0
    max_temperature: 100.0
    derate_start: 80.0
    windings:
      - type: loop
        radius: 0.120
        position: [-0.060, 0.0, 0.0]
        axis: [1.0, 0.0, 0.0]
  # y pair: R = 150 mm (outermost), 200 turns, planes at y = +-75 mm.
  # Wire 200 x 2 pi 0.15 m = 188 m -> 1.56 Ohm at 20 C, 1.75 Ohm at 50 C; copper 3.51 kg.
  # C = 3.51 x 385 + 0.7 x 900 = 1980 J/K; R_th 0.6 K/W (surface ~0.11 m^2).
  - name: y_pos
    role: field By (with y_neg), dBy/dy (against y_neg) -> dBz/dz for m = +z
    turns: 200
    resistance: 1.75
    current_limit: 8.0
    inductance: 0.02
    supply_voltage: 24.0
    thermal_resistance: 0.6
    heat_capacity: 1980.0
    ambient_temperature: 25.0
    max_temperature: 100.0
    derate_start: 80.0
    windings:
      - type: loop
        radius: 0.150
        position: [0.0, 0.075, 0.0]
        axis: [0.0, 1.0, 0.0]
  - name: y_neg
    role: field By (with y_pos), dBy/dy (against y_pos) -> dBz/dz for m = +z
    turns: 200
    resistance: 1.75
    current_limit: 8.0
    inductance: 0.02
    supply_voltage: 24.0
    thermal_resistance: 0.6
    heat_capacity: 1980.0
    ambient_temperature: 25.0
    max_temperature: 100.0
    derate_start: 80.0
    windings:
      - type: loop
        radius: 0.150
        position: [0.0, -0.075, 0.0]
        axis: [0.0, 1.0, 0.0]
  # Golay x: four saddles on a cylinder of radius a = 35 mm (a 70 mm bore, inside every loop:
  # |x|, |y| <= 35 mm stay clear of the x and y planes, and the saddles pass through the z rings'
  # holes), 120 degree arcs at |z| = 0.389 a = 13.6 mm and 2.57 a = 90.0 mm (Golay's positions,
  # which cancel the leading non-linear terms of the gradient). Saddles at phi = 0 and 180 deg
  # carry opposite currents: Bz = G x, Bx = G z near the centre, no field at the centre.
  # G = 0.734 mu0 N I / a^2 = 0.0753 T/m/A with N = 100 (magpylib, 16 chords per arc; a fine
  # Biot-Savart sum over true arcs gives 0.0751), so u_max needs about 1 A.
  # Wire per turn 4 x (2 x 2 pi/3 a + 2 x 2.18 a) = 1.20 m; x 100 turns = 120 m of 1.0 mm wire ->
  # 2.62 Ohm at 20 C, 2.93 Ohm at 50 C; copper 0.84 kg; C = 0.84 x 385 + 0.3 x 1000 = 620 J/K;
  # R_th 2.0 K/W (in the bore); tau ~ 21 min. At the 5 A limit (73 W) it would settle at 172 C.
  - name: golay_x
    role: transverse gradient dBz/dx = dBx/dz
    turns: 100
    resistance: 2.93
    current_limit: 5.0
    inductance: 0.006
    supply_voltage: 20.0
    thermal_resistance: 2.0
    heat_capacity: 620.0
    ambient_temperature: 25.0
    max_temperature: 80.0
    derate_start: 60.0
    windings:
      - {type: saddle, radius: 0.035, z: [0.0136, 0.0900], phi: 0.0, span: 120.0, sense: 1}
      - {type: saddle, radius: 0.035, z: [0.0136, 0.0900], phi: 180.0, span: 120.0, sense: -1}
      - {type: saddle, radius: 0.035, z: [-0.0136, -0.0900], phi: 0.0, span: 120.0, sense: 1}
      - {type: saddle, radius: 0.035, z: [-0.0136, -0.0900], phi: 180.0, span: 120.0, sense: -1}
  # Golay y: the x set turned by 90 degrees about z, one layer out on a cylinder of radius
  # a = 45 mm (the two sets cannot share a radius: their saddles would cross), arcs at
  # |z| = 0.389 a = 17.5 mm and 2.57 a = 115.7 mm. Same 100 turns and wire: G scales as 1 / a^2,
  # 0.0455 T/m/A (u_max at 1.7 A), and the wire as a: 1.54 m per turn, 154 m -> 3.37 Ohm at 20 C,
  # 3.77 Ohm at 50 C; copper 1.08 kg; C = 1.08 x 385 + 0.3 x 1000 = 720 J/K; R_th 2.0 K/W.
  - name: golay_y
    role: transverse gradient dBz/dy = dBy/dz
    turns: 100
    resistance: 3.77
    current_limit: 5.0
    inductance: 0.008
    supply_voltage: 20.0
    thermal_resistance: 2.0
    heat_capacity: 720.0
    ambient_temperature: 25.0
    max_temperature: 80.0
    derate_start: 60.0
    windings:
      - {type: saddle, radius: 0.045, z: [0.0175, 0.1157], phi: 90.0, span: 120.0, sense: 1}
      - {type: saddle, radius: 0.045, z: [0.0175, 0.1157], phi: 270.0, span: 120.0, sense: -1}
      - {type: saddle, radius: 0.045, z: [-0.0175, -0.1157], phi: 90.0, span: 120.0, sense: 1}
      - {type: saddle, radius: 0.045, z: [-0.0175, -0.1157], phi: 270.0, span: 120.0, sense: -1}
