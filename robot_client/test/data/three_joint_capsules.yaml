capsules:
  - {link: l2, centre: [0.15, 0, 0], axis: [1, 0, 0], radius: 0.03, length: 0.3}
  - {link: l3, centre: [0.125, 0, 0], axis: [1, 0, 0], radius: 0.025, length: 0.25}
