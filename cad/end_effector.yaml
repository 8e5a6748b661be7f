# leafkit end-effector parameters (thesis section 2.2).
# Millimetres unless a name says otherwise (_kg, _deg, _g_cm3).  Edit here, or override one value
# on the command line:  leafkit cad export --set tray.holes=24 --set tray.radius=auto
# Thesis values are marked (thesis); the rest are documented engineering choices (docs/cad.md).
units: mm

material:  # Printing material and the slicer settings that set a printed part's mass.
  name: PLA      # material name (documentation only)
  density_g_cm3: 1.24     # density of the solid filament, g/cm^3 (PLA: 1.24)
  infill: 0.3      # infill fraction of the interior, 0..1
  shell_mm: 1.2      # solid skin (perimeters, top/bottom layers), mm

sample:  # The leaf disc (requirement b).
  diameter: 20.0     # leaf sample diameter, mm (requirement b: 20 mm); sets the punch diameter

tray:  # Circular sample tray: ``holes`` pockets on a pitch circle, keyed to the trilobe shaft.
  holes: 20       # number of sample pockets (requirement c: 20)
  radius: 88.0     # outer radius, mm, or 'auto' for the smallest that fits the holes (thesis: 100 mm)
  thickness: 12.0     # tray thickness, mm
  hole_clearance: 1.0      # pocket diameter minus sample diameter, mm (thesis: 21 mm pockets for 20 mm samples)
  rim: 2.5      # wall between a pocket and the tray's outer edge, mm
  min_wall: 2.0      # thinnest wall allowed anywhere in the tray (between pockets, to the hub), mm
  pocket_floor: 1.2      # floor under each pocket, mm
  drain_diameter: 3.0      # push-out / drain hole through each pocket floor, mm

shaft:  # Trilobe shaft: r(theta) = mean_radius + lobe_amplitude cos(lobes theta), D-bore for the stepper shaft.
  lobes: 3        # number of lobes (thesis: three-leaf shaft)
  mean_radius: 7.0      # mean radius of the lobed profile, mm
  lobe_amplitude: 1.5      # lobe amplitude, mm (profile radius runs mean -/+ amplitude)
  fit_clearance: 0.2      # radial clearance of the tray's keyed hole around the shaft, mm
  bore_diameter: 5.1      # bore for the stepper shaft, mm (5 mm shaft + 0.1 mm)
  bore_flat: 4.6      # bore size across its D-flat, mm (Nema 17 shaft: 4.5 mm across the flat)
  end_gap: 0.5      # gap between the shaft's bottom and the stepper's boss, mm
  top_cap: 1.0      # least material above the stepper shaft's end inside the bore, mm
  index_rib: 2.0      # index rib along lobe 0's tip (a groove in the tray under pocket 0): the tray goes on one way only, mm; 0 = none

bottom_tray:  # The dish the sample tray turns in; the lid is hinged to it, the stepper mount bolts under it.
  floor: 3.0      # floor thickness, mm
  wall: 2.5      # side wall thickness, mm
  radial_clearance: 1.0      # gap between the sample tray and the wall, mm
  top_gap: 0.5      # gap between the sample tray's top and the lid, mm
  shaft_clearance: 0.5      # radial gap around the shaft in the floor, mm
  bolt_circle: 56.0     # diameter of the circle through the 4 M3 bolts to the stepper mount (at 0/90/180/270 deg), mm
  bolt_clearance: 3.4      # M3 clearance hole, mm
  countersink: 6.5      # countersink diameter for flat-head M3 screws (flush with the floor), mm

hinge:  # Knuckle hinge between the bottom tray (two outer knuckles) and the lid (middle knuckle).
  pin_diameter: 3.0      # hinge pin, mm (3 mm steel pin or M3 screw)
  pin_clearance: 0.2      # pin hole minus pin diameter, mm
  knuckle_radius: 3.5      # knuckle outer radius, mm
  knuckle_width: 10.0     # width of one knuckle along the pin, mm
  gap: 0.4      # gap between neighbouring knuckles and to the wall, mm

lid:  # Round lid over the tray; carries the die and the punch bracket over one pocket.
  thickness: 4.0      # lid thickness, mm (holds thread-forming M3 screws)
  screw_pilot: 2.5      # pilot hole for thread-forming M3 screws, mm
  pilot_depth: 3.2      # pilot hole depth, mm; blind, so the pockets under them stay closed (requirement e)

die:  # Cutting plate: the leaf lies on it; the punch shears the disc through its hole.
  thickness: 4.0      # plate thickness, mm
  margin: 3.85     # plate on each side of the die hole along the radius, mm (length = die hole + 2 margin)
  clearance: 0.15     # radial clearance between punch and die hole, mm
  screw_inset: 6.0      # screw hole distance from the plate's radial ends, mm

punch:  # Punch: a cylinder of the sample's diameter with a relieved face (a sharp ring edge) and a stem.
  length: 18.0     # length of the cutting body, mm
  relief_depth: 1.5      # depth of the conical relief in the cutting face, mm
  land: 1.0      # width of the flat cutting ring around the relief, mm

collar:  # Shaft collar joining the solenoid's plunger to the punch's stem (set screws).
  outer_diameter: 20.0     # outer diameter, mm
  length: 16.0     # length, mm; the plunger and the stem each enter half of it
  bore_clearance: 0.2      # bore minus plunger diameter, mm
  set_screw: 2.5      # radial set-screw hole (M3 tapping drill), mm

bracket:  # Bridge bracket on the die: two uprights and a top plate that holds the solenoid's bushing.
  window: 36.0     # clear width between the uprights (the leaf enters through it), mm
  upright: 5.0      # upright thickness, mm
  plate: 5.0      # top plate thickness, mm
  foot: 10.0     # foot width outside each upright, mm
  leaf_gap: 4.0      # gap between the die and the retracted punch (leaf slot), mm
  screw_clearance: 3.4      # M3 clearance hole, mm
  bushing_clearance: 0.4      # plate hole minus solenoid bushing diameter, mm

solenoid:  # Bought part: the thesis's sealed linear solenoid (12 V, 59 W, 191 ozf at 10 % stroke).
  body_diameter: 38.1     # body diameter, mm (1.5 in, assumed)
  body_length: 50.8     # body length, mm (2.0 in, assumed)
  bushing_diameter: 15.9     # threaded mounting bushing, mm (5/8 in, assumed)
  bushing_length: 9.5      # bushing length below the body, mm (assumed)
  plunger_diameter: 9.5      # plunger diameter, mm (3/8 in, assumed)
  plunger_extension: 14.0     # retracted plunger length below the bushing, mm (assumed)
  stroke: 12.7     # stroke, mm (0.5 in, assumed)
  nut_thickness: 3.0      # bushing nut thickness, mm
  mass_kg: 0.45     # mass, kg (data/components.yaml, thesis solenoid)

stepper:  # Bought part: Nema 17 stepper (NEMA ICS 16: 42.3 mm face, 31 mm M3 pattern, 5 mm shaft).
  face: 42.3     # square face, mm
  body_length: 40.0     # body length, mm (0.46 N m class)
  hole_spacing: 31.0     # M3 mounting hole pattern, mm
  boss_diameter: 22.0     # pilot boss diameter, mm
  boss_height: 2.0      # pilot boss height, mm
  shaft_diameter: 5.0      # shaft diameter, mm
  shaft_flat: 4.5      # shaft size across its D-flat, mm
  shaft_length: 24.0     # shaft length above the face, mm
  step_angle_deg: 1.8      # full-step angle, deg
  mass_kg: 0.28     # mass, kg (typical 40 mm Nema 17)

stepper_mount:  # Plate between the stepper's face and the bottom tray's floor; its thickness spaces the shaft.
  thickness: 11.0     # plate thickness, mm (sets how far the stepper shaft reaches up)
  diameter: 68.0     # round plate diameter, mm
  screw_clearance: 3.4      # M3 clearance for the stepper screws, mm
  counterbore_diameter: 6.5      # counterbore for the M3 socket heads, mm
  counterbore_depth: 3.5      # counterbore depth, mm
  boss_clearance: 1.0      # radial clearance around the stepper's pilot boss, mm

hardware:  # Screws, nuts and the hinge pin, as one mass allowance.
  mass_kg: 0.03     # screws, nuts, hinge pin, kg
