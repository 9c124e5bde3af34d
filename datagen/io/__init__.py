"""Files: EXR stacks, PNG previews and the scene file format. Renderers never import this."""
