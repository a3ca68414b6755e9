# Panda self-collision capsules (link frames, radius without margin), from spec/panda-facts.md.
# link7 carries its off-axis capsule twice, as given and yawed by -pi/4, because the public
# description applies an extra yaw to link7's visual frame: both placements are covered.
capsules:
  - {link: panda_link0, centre: [-0.075, 0, 0.06], axis: [1, 0, 0], radius: 0.06, length: 0.03}
  - {link: panda_link1, centre: [0, 0, -0.1915], axis: [0, 0, 1], radius: 0.06, length: 0.283}
  - {link: panda_link2, centre: [0, 0, 0], axis: [0, 0, 1], radius: 0.06, length: 0.12}
  - {link: panda_link3, centre: [0, 0, -0.145], axis: [0, 0, 1], radius: 0.06, length: 0.15}
  - {link: panda_link4, centre: [0, 0, 0], axis: [0, 0, 1], radius: 0.06, length: 0.12}
  - {link: panda_link5, centre: [0, 0, -0.26], axis: [0, 0, 1], radius: 0.06, length: 0.1}
  - {link: panda_link5, centre: [0, 0.08, -0.13], axis: [0, 0, 1], radius: 0.025, length: 0.14}
  - {link: panda_link6, centre: [0, 0, -0.03], axis: [0, 0, 1], radius: 0.05, length: 0.08}
  - {link: panda_link7, centre: [0, 0, 0.01], axis: [0, 0, 1], radius: 0.04, length: 0.14}
  - {link: panda_link7, centre: [0.06, 0, 0.082], axis: [1, 0, 0], radius: 0.03, length: 0.01}
  - {link: panda_link7, centre: [0.0424264, -0.0424264, 0.082], axis: [0.707107, -0.707107, 0], radius: 0.03, length: 0.01}
  - {link: panda_hand, centre: [0, 0, 0.04], axis: [0, 1, 0], radius: 0.04, length: 0.1}
  - {link: panda_hand, centre: [0, 0, 0.1], axis: [0, 1, 0], radius: 0.02, length: 0.1}
