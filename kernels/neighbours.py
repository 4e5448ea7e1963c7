"""Neighbour list with a skin (a Verlet list), rebuilt only when a grain has moved far enough.

The list holds every pair of grains of one world whose bounding spheres, at the positions of
its last rebuild, were closer than ``skin`` (m) apart; each pair once, the lower index first.
While no grain has moved more than skin / 2 from its rebuild position, two grains whose
bounding spheres overlap now are in the list: their centres came at most ``skin`` closer. The
per-step candidate tests (``forces.find_candidates``) then run over the list, one thread per
pair, instead of a hash-grid query per grain every step.

Why: in the compaction's quasi-static steps a grain moves nanometres a step. On the coarse sand
at 50 MPa (8,093 grains, H200) the per-grain query was 1.26 ms of a 2.9 ms step, with one
thread per grain and a long serial loop over the cell's grains; the grid was rebuilt each step.

A step launches the hash-grid build (see ``Simulation._launch_steps``), then
``build_neighbours`` (or, with no grid, ``build_neighbours_all_pairs``), which returns at once
unless the rebuild is flagged: it tests the flag itself, so a recorded graph needs no
conditional node. The rebuild lists its pairs with a count of its own (the fill), which
``forces.find_candidates`` reads while the rebuild is flagged, and which ``hand_over_rebuild``,
at the end of the step (``platen.end_step``), makes the list's count and sets back to zero for
the next. The step before prepares each grain's part of the next (``prepare_next_step``, in
``integrate``): its candidate counts cleared, and the next rebuild flagged when it has moved
past half the skin. No kernel of its own clears, flags or hands over: at a few hundred grains
every launch of a step costs 3-7 us on an H200, about what its work does.
"""
import warp as wp

from .precision import scalar, vec3
from .tables import EMPTY_ROW, GrainTable


@wp.func
def prepare_next_step(
    i: int,
    half_skin: scalar,
    frozen: bool,
    pos_in: wp.array(dtype=vec3),
    rebuild_pos_in: wp.array(dtype=vec3),
    # the contact table this step read, which the next one writes:
    read_partner_in: wp.array2d(dtype=wp.int32),
    read_shear_in: wp.array2d(dtype=vec3),
    read_roll_in: wp.array2d(dtype=vec3),
    read_count: wp.array(dtype=wp.int32),
    # the table this step wrote, which the next one reads:
    written_partner_out: wp.array2d(dtype=wp.int32),
    written_shear_out: wp.array2d(dtype=vec3),
    written_roll_out: wp.array2d(dtype=vec3),
    written_count_out: wp.array(dtype=wp.int32),
    touching_count_out: wp.array(dtype=wp.int32),
    rebuild_next_out: wp.array(dtype=wp.int32),
):
    """Row ``i``'s part of the next step, at the end of this one (its position is final):
    find_candidates claims the next contact table's slots, and order_partners counts touching
    partners, with atomics from zero; the next step rebuilds the neighbour list when the grain
    has moved more than half the skin since the last rebuild (``end_step`` raises the flag).

    A ``frozen`` row (its world's time step 0) has no candidates: its contacts, as the last
    step that computed them left them, are copied into the table this step wrote, and the
    table it read keeps them for the step after. So both tables hold them while the world is
    frozen, and ``Simulation`` clears the next table's row where the world starts again."""
    touching_count_out[i] = 0
    if frozen:
        count = read_count[i]
        for k in range(count):
            written_partner_out[i, k] = read_partner_in[i, k]
            written_shear_out[i, k] = read_shear_in[i, k]
            written_roll_out[i, k] = read_roll_in[i, k]
        written_count_out[i] = count
    else:
        read_count[i] = 0
    if wp.length_sq(pos_in[i] - rebuild_pos_in[i]) > half_skin * half_skin:
        rebuild_next_out[0] = 1


@wp.func
def empty_pair_list(thread: int, pair_count_out: wp.array(dtype=wp.int32)):
    """The step's pair list emptied by the first thread of the neighbour list's kernel, which
    runs before ``forces.find_candidates`` fills it: the count of the last step's pairs stays
    readable between steps, and no kernel of its own clears it."""
    if thread == 0:
        pair_count_out[0] = 0


@wp.func
def list_if_near(
    grains: GrainTable,
    skin: scalar,
    pos_in: wp.array(dtype=vec3),
    i: int,
    j: int,
    x_i: vec3,
    r_i: scalar,
    neighbour_pairs_out: wp.array(dtype=wp.vec2i),
    neighbour_fill_out: wp.array(dtype=wp.int32),
    overflow_out: wp.array(dtype=wp.int32),
):
    """Lists the pair (i, j) if their bounding spheres are within ``skin`` of each other."""
    reach = r_i + grains.bound_radius[j] + skin
    if wp.length_sq(pos_in[j] - x_i) < reach * reach:
        k = wp.atomic_add(neighbour_fill_out, 0, 1)
        if k < neighbour_pairs_out.shape[0]:
            neighbour_pairs_out[k] = wp.vec2i(i, j)
        else:
            # the host widens the list with the contact table at the next check
            wp.atomic_add(overflow_out, 0, 1)


@wp.kernel
def build_neighbours(
    # Model:
    grains: GrainTable,
    grid: wp.uint64,
    max_bound_radius: scalar,
    skin: scalar,
    # Data in:
    pos_in: wp.array(dtype=vec3),
    rebuild_in: wp.array(dtype=wp.int32),
    # Data out:
    neighbour_pairs_out: wp.array(dtype=wp.vec2i),
    neighbour_fill_out: wp.array(dtype=wp.int32),
    rebuild_pos_out: wp.array(dtype=vec3),
    overflow_out: wp.array(dtype=wp.int32),
    pair_count_out: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    empty_pair_list(i, pair_count_out)
    if rebuild_in[0] == 0 or grains.world[i] == EMPTY_ROW:
        return
    x_i = pos_in[i]
    r_i = grains.bound_radius[i]
    for j in wp.hash_grid_query(grid, x_i, r_i + max_bound_radius + skin, grains.world[i]):
        if j > i:
            list_if_near(grains, skin, pos_in, i, j, x_i, r_i, neighbour_pairs_out, neighbour_fill_out, overflow_out)
    rebuild_pos_out[i] = x_i


@wp.kernel
def build_neighbours_all_pairs(
    # Model:
    grains: GrainTable,
    world_rows: wp.array(dtype=wp.int32),
    world_row_span: wp.array(dtype=wp.vec2i),
    skin: scalar,
    tile_rows: int,
    # Data in:
    pos_in: wp.array(dtype=vec3),
    rebuild_in: wp.array(dtype=wp.int32),
    # Data out:
    neighbour_pairs_out: wp.array(dtype=wp.vec2i),
    neighbour_fill_out: wp.array(dtype=wp.int32),
    rebuild_pos_out: wp.array(dtype=vec3),
    overflow_out: wp.array(dtype=wp.int32),
    pair_count_out: wp.array(dtype=wp.int32),
):
    """``build_neighbours`` without a grid: each row against every row of its world.

    ``world_rows`` lists the rows in use world by world, each world's in ascending order (-1
    past them), and ``world_row_span`` each world's (first, end) in that list. Thread (k, tile)
    tests the k-th listed row i against the rows of its world in window ``tile`` of
    ``tile_rows`` (listed after i, so of higher index): the same pairs, by the same test. For
    a few thousand grains a world on a GPU: no grid to build at every step (about 25 us of a
    0.2 ms step on an H200, where the build cannot sit in a conditional graph node), for a
    rebuild every few tens of steps, and ten worlds test ten times one world's pairs, not a
    hundred times."""
    k, tile = wp.tid()
    empty_pair_list(k + tile, pair_count_out)
    if rebuild_in[0] == 0:
        return
    i = world_rows[k]
    if i < 0:
        return
    x_i = pos_in[i]
    r_i = grains.bound_radius[i]
    span = world_row_span[grains.world[i]]
    window = span[0] + tile * tile_rows
    for listed in range(wp.max(k + 1, window), wp.min(window + tile_rows, span[1])):
        list_if_near(grains, skin, pos_in, i, world_rows[listed], x_i, r_i, neighbour_pairs_out, neighbour_fill_out, overflow_out)
    if tile == 0:
        rebuild_pos_out[i] = x_i


@wp.func
def listed_pairs(rebuild: wp.array(dtype=wp.int32), neighbour_fill: wp.array(dtype=wp.int32),
                 neighbour_count: wp.array(dtype=wp.int32)) -> int:
    """Pairs in the list this step: the rebuild's fill while a rebuild is flagged, else the count."""
    if rebuild[0] != 0:
        return neighbour_fill[0]
    return neighbour_count[0]


@wp.func
def hand_over_rebuild(rebuild: wp.array(dtype=wp.int32), rebuild_next: wp.array(dtype=wp.int32),
                      neighbour_fill: wp.array(dtype=wp.int32), builds: wp.array(dtype=wp.int32),
                      neighbour_count: wp.array(dtype=wp.int32)):
    """At the end of a step (one thread, once every reader of the fill is done): after a
    rebuild the fill becomes the list's count and is cleared; the flag becomes the next
    step's (``prepare_next_step``)."""
    if rebuild[0] != 0:
        neighbour_count[0] = neighbour_fill[0]
        neighbour_fill[0] = 0
        builds[0] = builds[0] + 1
    rebuild[0] = rebuild_next[0]
    rebuild_next[0] = 0
