"""The reproduction of the paper: demonstrations → edited demos → trained controllers → evaluation, and its ablations."""
