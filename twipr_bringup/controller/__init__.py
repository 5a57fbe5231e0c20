"""Your own outer-loop controller in the graph's place (docs/controller_contract.md)."""
