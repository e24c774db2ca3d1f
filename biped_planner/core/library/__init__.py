"""The gait library: verified plans stored on a speed x step-length grid, the start of every request.

One module per job (the answer path that uses the library is core/answer.py):
    store.py              the stored format: GridPoint, LibraryGrid, LibraryEntry (point files), manifest, config
                          hash, the walk pieces' index
    lookup.py             the library in use: GaitLibrary (nearest entry, restored start plans), load_library
    build.py              the build: cold solves, the common mesh, neighbour passes (build_library)
    continuation_map.py   the continuation map: run_map, far starts, edge probes (docs/feasibility.md)
    maintain.py           in place on a folder: sensitivities, remesh, merge
    pieces.py             stored walk pieces: their build (build_pieces) and use by walks (LibrarySteps)
Every entry also holds its optimum's multipliers and parametric sensitivities (core.sensitivity). Format and
sizes: docs/library.md.
"""
