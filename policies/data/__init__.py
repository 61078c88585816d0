"""What demos become: the 10-D action representation, and the episodes, action chunks and
training samples read from recorded demos. The lowest layer of ``policies``: it imports
nothing from the rest of the package."""
