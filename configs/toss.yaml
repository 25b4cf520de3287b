# Main job: python -m jaxtoss [key=value ...]
# Solves the minimum-speed toss (jaxtoss.shooting) from a release point to a landing point for
# the default object and writes the flight as a PNG. Later stages grow this into the planner.
defaults:
  - shooting: default
  - _self_

release_position: [0.68, 0.0, 0.37]   # m, the authors' default release position (setup.md)
landing_position: [1.00, 0.10, 0.25]  # m, a point on the conveyor's tray surface (z = 0.25)
object:                               # the paper's box (setup.md); eta from Eq. 8
  mass: 1.9
  size: 0.26
  drag_coefficient: 1.05
  air_density: 1.2
eta: null                             # 1/m; null: computed from the object
x64: false
figure: toss.png                      # written into the Hydra run directory

hydra:
  run:
    dir: outputs/toss/${now:%Y-%m-%d_%H-%M-%S}
