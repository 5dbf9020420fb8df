"""Faces with morph targets: glTF in and out, the default face, numpy blend, moderngl renderer."""
