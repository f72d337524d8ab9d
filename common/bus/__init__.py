"""The bus: key expressions, message types and their codec, Zenoh sessions, nodes,
admission, faults and rejections."""
