# A subsea Christmas tree: twelve actuated valves on one SIIS Level 2 CANopen line.
#   svanode --bus ws://127.0.0.1:54701/ --field examples/field-tree.yaml
# See docs/field.md. Every node is a complete CANopen device; its configuration is
# `defaults`, then its own `config` file, then its `actuator` overrides (merged key by key).
name: tree-1
description: production tree, 12 valves, node-IDs 0x20..0x2B
defaults:
  controller: {max_speed_rpm: 3000.0}
nodes:
  - {node_id: 0x20, tag: PMV}        # production master valve
  - {node_id: 0x21, tag: PWV}        # production wing valve
  - {node_id: 0x22, tag: AMV}        # annulus master valve
  - {node_id: 0x23, tag: AWV}        # annulus wing valve
  - node_id: 0x24
    tag: XOV                         # crossover valve: a heavier process load
    actuator:
      plant: {load: {coulomb: 220.0, process_torque: 45.0}}
  - {node_id: 0x25, tag: CIV-1}      # chemical injection valves
  - {node_id: 0x26, tag: CIV-2}
  - {node_id: 0x27, tag: CIV-3}
  - node_id: 0x28
    tag: PCV                         # production choke: its pump has worn
    actuator:
      plant: {pump: {eta_ref: 0.80}}
  - {node_id: 0x29, tag: AAV}        # annulus access valve
  - node_id: 0x2A
    tag: MIV                         # methanol injection: its position sensor reads 2 deg high
    faults:
      - {sensor: position, kind: BIAS, value: 2.0}
  - {node_id: 0x2B, tag: XV-SPARE, start_off: true}  # a spare: comes up unpowered (S1)
