"""mapqual.formats: everything that touches bytes on disk — bags, clouds, meshes, OctoMap files, results."""
