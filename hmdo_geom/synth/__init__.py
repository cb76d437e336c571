"""The synthetic world: rigs, dolls, rendering."""
