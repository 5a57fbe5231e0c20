"""Examples that use only the documented interfaces (docs/controller_contract.md)."""
