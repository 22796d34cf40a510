"""HM3D scenes: glTF reading into the y-up world, semantic.txt, texture and instance shading, rendering."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from _hm3d_inputs import (
    FLOAT,
    FLOOR_RGB,
    FRIDGE_HI,
    FRIDGE_LO,
    HEX,
    PLANT_LO,
    QUADRANTS,
    UINT16,
    UINT32,
    WALL_RGB,
    GlbWriter,
    goat_content,
    write_two_room_scene,
)

from msgnav_replay.dataset import DatasetError
from msgnav_replay.dataset.build import Camera, intrinsics_from_hfov, look_pose, render
from msgnav_replay.dataset.build._render import render_instances
from msgnav_replay.dataset.sources.hm3d import (
    PackedTextures,
    SemanticMesh,
    TextureShading,
    find_scene_files,
    instance_boxes,
    load_hm3d_scene,
    parse_goat_content,
    read_glb,
    read_render_mesh,
    read_semantic_table,
    render_triangle_ids,
    semantic_mesh,
    semantic_triangle_ids,
    shade_instances,
)
from msgnav_replay.dataset.sources.hm3d._gltf import TexturedMesh
from msgnav_replay.dataset.sources.hm3d._shading import (
    sample_bilinear,
    sample_nearest,
    shade_rgb,
    texture_pages,
)

TRIANGLE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _one_triangle_glb(path, **node_fields):
    writer = GlbWriter()
    mesh = writer.mesh([{"positions": TRIANGLE, "triangles": [[0, 1, 2]]}])
    writer.node(mesh=mesh, **node_fields)
    return writer.write(path)


def test_vertex_lands_in_the_y_up_world_after_parent_then_child_transform(tmp_path):
    # Child node: scale 2, then 90 degrees about file +z ([x, y, z, w] = [0, 0, sin 45, cos 45]); parent:
    # translation (1, 2, 3). File vertex (1, 0, 0) -> scale (2, 0, 0) -> rotate (0, 2, 0) -> translate
    # (1, 4, 3); world = (x, z, -y) = (1, 3, -4). Vertex (0, 1, 0) -> (0, 2, 0) -> (-2, 0, 0) -> (-1, 2, 3)
    # -> world (-1, 3, -2).
    writer = GlbWriter()
    mesh = writer.mesh([{"positions": TRIANGLE, "triangles": [[0, 1, 2]]}])
    child = writer.node(
        root=False, mesh=mesh, scale=[2, 2, 2], rotation=[0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    )
    writer.node(children=[child], translation=[1, 2, 3])
    mesh = read_glb(writer.write(tmp_path / "x.glb"))
    np.testing.assert_allclose(mesh.vertices[1], [1.0, 3.0, -4.0], atol=1e-6)
    np.testing.assert_allclose(mesh.vertices[2], [-1.0, 3.0, -2.0], atol=1e-6)
    assert mesh.vertices.dtype == np.float32 and mesh.triangles.dtype == np.uint32


def test_node_matrix_is_read_column_major(tmp_path):
    # A translation matrix stored column-major ends in [5, 6, 7, 1]: file (0, 0, 0) -> (5, 6, 7) -> world
    # (5, 7, -6).
    matrix = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 5, 6, 7, 1]
    mesh = read_glb(_one_triangle_glb(tmp_path / "m.glb", matrix=matrix))
    np.testing.assert_allclose(mesh.vertices[0], [5.0, 7.0, -6.0], atol=1e-6)


def test_normalised_uvs_and_sparse_positions_are_decoded(tmp_path):
    writer = GlbWriter()
    positions = writer.accessor(TRIANGLE, FLOAT, "VEC3")
    # Normalised uint16 UVs (KHR_mesh_quantization): 65535 -> 1.0, 32768 -> 32768 / 65535 = 0.500008.
    uvs = writer.accessor(np.array([[0, 0], [65535, 0], [32768, 65535]]), UINT16, "VEC2", normalized=True)
    indices = writer.accessor(np.array([0, 1, 2]), UINT32, "SCALAR")
    # Sparse substitution: vertex 2 of the positions becomes (0, 0, 4): file (0, 0, 4) -> world (0, 4, 0).
    writer.json["accessors"][positions]["sparse"] = {
        "count": 1,
        "indices": {"bufferView": writer._view(np.array([2], "<u4").tobytes()), "componentType": UINT32},
        "values": {"bufferView": writer._view(np.array([0, 0, 4], "<f4").tobytes())},
    }
    material = writer.material(writer.texture(QUADRANTS))
    writer.json["meshes"].append(
        {
            "primitives": [
                {
                    "attributes": {"POSITION": positions, "TEXCOORD_0": uvs},
                    "indices": indices,
                    "material": material,
                }
            ]
        }
    )
    writer.node(mesh=0)
    mesh = read_glb(writer.write(tmp_path / "q.glb", extensions_required=("KHR_mesh_quantization",)))
    np.testing.assert_allclose(mesh.uvs[2], [32768 / 65535, 1.0], atol=1e-7)
    np.testing.assert_allclose(mesh.vertices[2], [0.0, 4.0, 0.0], atol=1e-6)


def test_basis_textures_are_refused_with_the_glb_download_named(tmp_path):
    writer = GlbWriter()
    writer.json["images"].append({"uri": "t.ktx2", "mimeType": "image/ktx2"})
    writer.json["textures"].append({"extensions": {"KHR_texture_basisu": {"source": 0}}})
    material = writer.material(texture=0)
    writer.node(
        mesh=writer.mesh(
            [{"positions": TRIANGLE, "triangles": [[0, 1, 2]], "uvs": TRIANGLE[:, :2], "material": material}]
        )
    )
    path = writer.write(tmp_path / "X.basis.glb")
    with pytest.raises(DatasetError, match=r"X\.basis\.glb field 'textures\[0\]'.*glb download"):
        read_glb(path)


def test_required_extension_that_is_not_supported_names_the_field(tmp_path):
    writer = GlbWriter()
    writer.node(mesh=writer.mesh([{"positions": TRIANGLE, "triangles": [[0, 1, 2]]}]))
    path = writer.write(tmp_path / "d.glb", extensions_required=("KHR_draco_mesh_compression",))
    with pytest.raises(DatasetError, match="field 'extensionsRequired'.*KHR_draco_mesh_compression"):
        read_glb(path)


def test_dangling_reference_names_the_list_it_points_past(tmp_path):
    writer = GlbWriter()
    writer.node(mesh=writer.mesh([{"positions": TRIANGLE, "triangles": [[0, 1, 2]], "material": 3}]))
    with pytest.raises(DatasetError, match=r"field 'primitives\[\]\.material': refers to 3, but there are 0"):
        read_glb(writer.write(tmp_path / "dangling.glb"))


def test_truncated_file_is_one_clear_error(tmp_path):
    path = tmp_path / "broken.glb"
    path.write_bytes(b"glTF\x02\x00\x00\x00")
    with pytest.raises(DatasetError, match="broken.glb: not a readable glTF file"):
        read_glb(path)


@pytest.fixture(scope="module")
def scene_folder(tmp_path_factory):
    return write_two_room_scene(tmp_path_factory.mktemp("hm3d") / "hm3d" / "val" / "00800-TEEsavR23oF")


def test_two_room_render_mesh_keeps_world_extent_and_textures(scene_folder):
    mesh = read_glb(scene_folder / "TEEsavR23oF.glb")
    # Authored in the world (x 0..8, y 0..2.5, z 0..4), stored z-up under a translating root node.
    np.testing.assert_allclose(mesh.vertices.min(0), [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(mesh.vertices.max(0), [8, 2.5, 4], atol=1e-6)
    # Walls, fridge and plant are textured (3 textures); the floor carries its factor as vertex colour.
    assert mesh.textures.widths.tolist() == [2, 2, 1]
    np.testing.assert_array_equal(mesh.textures.image(1), QUADRANTS)
    floor_vertices = mesh.triangles[mesh.triangle_texture == -1].ravel()
    assert (mesh.vertex_colours[floor_vertices] == FLOOR_RGB).all()


def _camera(position, yaw_deg=0.0, pitch_deg=0.0, size=33, hfov=90.0) -> Camera:
    fx, fy, cx, cy = intrinsics_from_hfov(size, size, hfov)
    return Camera(look_pose(np.asarray(position, float), yaw_deg, pitch_deg), fx, fy, cx, cy, size, size)


def test_rendered_pixels_have_the_hand_worked_colour_depth_and_instance(scene_folder):
    scene = load_hm3d_scene(
        find_scene_files(scene_folder.parents[2], "hm3d/val//00800-TEEsavR23oF/TEEsavR23oF.basis.glb"),
        texture_filter="nearest",
    )
    # 33 x 33, hfov 90: fx = 16.5 / tan 45 = 16.5, cx = cy = 16. Looking along +z, camera right = world -x.
    view = render(scene.scene_mesh(), _camera((0.725, 1.35, 1.2)), np.inf)
    # Centre ray hits the fridge front (z = 3.2) at (0.725, 1.35): depth 3.2 - 1.2 = 2.0. Its UV (0, 0) is
    # the front's top-left seen from -z, (x, y) = (0.9, 1.8): u = (0.9 - 0.725) / 0.7 = 0.25,
    # v = (1.8 - 1.35) / 1.8 = 0.25 -> the red quadrant; semantic texel 1 = fridge 14.
    assert view.rgb[16, 16].tolist() == QUADRANTS[0, 0].tolist()
    assert view.depth_mm[16, 16] == 2000
    assert view.instances[16, 16] == 14
    # Pixel (row 23, col 19): X/Z = 3 / 16.5, Y/Z = 7 / 16.5 at Z = 2: x = 0.725 - 0.364 = 0.361,
    # y = 1.35 - 0.848 = 0.502 -> u = 0.77, v = 0.72: the yellow quadrant.
    assert view.rgb[23, 19].tolist() == QUADRANTS[1, 1].tolist()
    # Pixel (row 16, col 0): direction (16 / 16.5, 0, 1) in the world misses the fridge and meets the far
    # wall z = 4 at z-depth 2.8 (x = 0.725 + 0.97 * 2.8 = 3.44, inside room one): wall colour, wall id 1.
    assert view.rgb[16, 0].tolist() == list(WALL_RGB)
    assert view.depth_mm[16, 0] == 2800
    assert view.instances[16, 0] == 1
    # Bottom row, centre column: Y/Z = 16 / 16.5 reaches the floor after z-depth 1.35 / 0.9697 = 1.392,
    # before the fridge: floor colour (untextured, its factor), floor painted black = unknown id 0.
    assert view.rgb[32, 16].tolist() == list(FLOOR_RGB)
    assert view.depth_mm[32, 16] == round(1000 * 1.35 * 16.5 / 16)  # 1392 mm
    assert view.instances[32, 16] == 0


def test_untextured_semantic_primitive_takes_its_id_from_vertex_colours(scene_folder):
    # The plant's semantic primitive has no texture, only COLOR_0 = linear(FF8000): sRGB bytes -> id 20.
    scene = load_hm3d_scene(find_scene_files(scene_folder, "TEEsavR23oF.basis.glb"))
    view = render(scene.scene_mesh(), _camera((6.3, 0.6, 1.0)), np.inf)
    assert view.instances[16, 16] == 20
    assert view.depth_mm[16, 16] == 2000  # plant front z = 3.0
    assert view.rgb[16, 16].tolist() == [40, 140, 40]


def test_instance_images_alone_are_the_renderers(scene_folder):
    # Recorded frames without instance images take them from the mesh: the same ids as a full render, which
    # here shows the fridge (14), a wall (1) and the floor's unknown id (0).
    mesh = load_hm3d_scene(find_scene_files(scene_folder, "TEEsavR23oF.basis.glb")).scene_mesh()
    camera = _camera((0.725, 1.35, 1.2))
    instances = render_instances(mesh, camera)
    assert np.array_equal(instances, render(mesh, camera, np.inf).instances)
    assert {0, 1, 14} <= set(np.unique(instances).tolist())


def test_rays_into_the_void_are_black_without_depth_or_instance(scene_folder):
    scene = load_hm3d_scene(find_scene_files(scene_folder, "TEEsavR23oF.basis.glb"))
    view = render(scene.scene_mesh(), _camera((4.0, 10.0, 2.0)), np.inf)  # above the open rooms: the sky
    assert view.depth_mm.max() == 0 and view.rgb.max() == 0 and view.instances.max() == 0


def test_nearest_texel_wraps_around_like_repeat():
    textures = PackedTextures(
        texels=QUADRANTS.reshape(-1, 3), offsets=np.array([0]), widths=np.array([2]), heights=np.array([2])
    )
    # uv (1.25, -0.25): column floor(2.5) = 2 -> 0, row floor(-0.5) = -1 -> 1: the blue texel (row 1, col 0).
    texel = sample_nearest(textures, np.array([0]), np.array([[1.25, -0.25]]))
    assert texel.tolist() == [QUADRANTS[1, 0].tolist()]


def test_bilinear_sample_is_exact_at_texel_centres_and_averages_between_them():
    textures = PackedTextures(
        texels=QUADRANTS.reshape(-1, 3), offsets=np.array([0]), widths=np.array([2]), heights=np.array([2])
    )
    samples = sample_bilinear(textures, np.array([0, 0]), np.array([[0.25, 0.75], [0.5, 0.5]]))
    # (0.25, 0.75) is the centre of texel (row 1, col 0); (0.5, 0.5) is equidistant from all four:
    # red (200+30+30+220) / 4 = 120, green (30+200+30+220) / 4 = 120, blue (30+30+200+40) / 4 = 75.
    np.testing.assert_allclose(samples[0], QUADRANTS[1, 0], atol=1e-4)
    np.testing.assert_allclose(samples[1], [120.0, 120.0, 75.0], atol=1e-4)


def _packed(*images: np.ndarray) -> PackedTextures:
    """Images [H, W, 3] one after another in one flat texel array."""
    sizes = [image.shape[0] * image.shape[1] for image in images]
    return PackedTextures(
        texels=np.concatenate([image.reshape(-1, 3) for image in images]),
        offsets=np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64),
        widths=np.array([image.shape[1] for image in images]),
        heights=np.array([image.shape[0] for image in images]),
    )


def test_textures_of_one_width_stack_into_pages_without_a_copy():
    textures = _packed(*(np.zeros((h, w, 3), np.uint8) for h, w in ((2, 4), (3, 4), (1, 8), (1, 8))))
    pages = texture_pages(textures)
    # 4 wide (rows 0-1, 2-4) in page 0, 8 wide (rows 0, 1) in page 1.
    assert pages.page.tolist() == [0, 0, 1, 1] and pages.first_row.tolist() == [0, 2, 0, 1]
    assert [image.shape for image in pages.images] == [(5, 4, 3), (2, 8, 3)]
    assert all(np.shares_memory(image, textures.texels) for image in pages.images)
    # At most 4 rows a page: the second 4-wide texture (2 + 3 rows) starts a page of its own.
    assert texture_pages(textures, max_rows=4).page.tolist() == [0, 1, 2, 2]


def test_fast_shading_wraps_a_textures_last_row_onto_its_own_first_row():
    # Two 4x2 textures stacked in one page: texture 0 rows white (255) and black; texture 1 rows 100 and 60.
    top = np.repeat([[255], [0]], 4 * 3, axis=1).reshape(2, 4, 3).astype(np.uint8)
    bottom = np.repeat([[100], [60]], 4 * 3, axis=1).reshape(2, 4, 3).astype(np.uint8)
    mesh = TexturedMesh(
        vertices=np.zeros((9, 3), dtype=np.float32),
        triangles=np.arange(9, dtype=np.uint32).reshape(3, 3),
        # Texel coordinates (u W - 0.5, v H - 0.5): triangle 0 at (1, 1.5), triangle 1 at (1, 0.5).
        uvs=np.array([[0.375, 1.0]] * 3 + [[0.375, 0.5]] * 3 + [[0.0, 0.0]] * 3, dtype=np.float32),
        vertex_colours=np.array([[0, 0, 0]] * 6 + [[10, 20, 30]] * 3, dtype=np.uint8),
        triangle_texture=np.array([0, 1, -1], dtype=np.int32),
        textures=_packed(top, bottom),
    )
    hits = SimpleNamespace(triangle=np.array([0, 1, 2, 3]), barycentric=np.full((4, 2), 0.25, np.float32))
    rgb = TextureShading(mesh).shade(hits)
    # Triangle 0, y = 1.5: halfway between its last row (0) and, wrapped, its first (255): 127.5 -> 128 (not
    # halfway to texture 1's first row, 50). Triangle 1, y = 0.5: (100 + 60) / 2 = 80. Triangle 2 is
    # untextured: its vertex colour. Triangle 3 is a miss: black.
    assert rgb.tolist() == [[128] * 3, [80] * 3, [10, 20, 30], [0, 0, 0]]


def test_fast_shading_over_several_pages_matches_the_exact_lookup_within_its_weight_steps():
    # A 16 x 12 and an 8 x 5 noise texture (two widths: two pages), UVs far outside [0, 1] (REPEAT).
    rng = np.random.default_rng(1)
    mesh = TexturedMesh(
        vertices=np.zeros((6, 3), dtype=np.float32),
        triangles=np.arange(6, dtype=np.uint32).reshape(2, 3),
        uvs=np.array([[-1.3, 0.2], [2.7, -0.9], [0.4, 3.1]] * 2, dtype=np.float32),
        vertex_colours=np.zeros((6, 3), dtype=np.uint8),
        triangle_texture=np.array([0, 1], dtype=np.int32),
        textures=_packed(*(rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for h, w in ((12, 16), (5, 8)))),
    )
    assert len(TextureShading(mesh).pages.images) == 2
    barycentric = rng.random((3000, 2)).astype(np.float32) / 2.0
    triangle = np.arange(3000) % 3  # triangles 0, 1 and a miss in turn
    fast = TextureShading(mesh).shade(SimpleNamespace(triangle=triangle, barycentric=barycentric))
    exact = shade_rgb(mesh, triangle, barycentric, "bilinear")
    # As for one texture: within 255 / 64 levels (1/64 texel off the exact position) plus one of rounding.
    difference = np.abs(fast.astype(int) - exact)
    assert difference.max() <= 5 and difference.mean() < 1.0
    assert (fast[triangle == 2] == 0).all()


def test_instance_shading_maps_unknown_colours_and_misses_to_zero():
    # One textured triangle whose texture is one texel of an unlisted colour, and a ray miss.
    semantic = SemanticMesh(
        vertices=TRIANGLE.astype(np.float32),
        triangles=np.array([[0, 1, 2]], np.uint32),
        uvs=np.full((3, 2), 0.5, np.float32),
        triangle_texture=np.array([0], np.int32),
        id_textures=PackedTextures(
            texels=np.array([0], np.uint16),
            offsets=np.array([0]),
            widths=np.array([1]),
            heights=np.array([1]),
        ),
        vertex_ids=np.zeros(3, np.uint16),
    )
    ids = shade_instances(
        semantic, np.array([0, 0xFFFFFFFF], np.uint32), np.array([[0.2, 0.2], [0, 0]], np.float32)
    )
    assert ids.tolist() == [0, 0]


def test_semantic_table_parses_quoted_categories_with_commas(scene_folder):
    table = read_semantic_table(scene_folder / "TEEsavR23oF.semantic.txt")
    assert sorted(table.instances) == [1, 14, 20, 31]
    plant = table.instances[20]
    assert (plant.category, plant.colour, plant.region) == ("plant, potted", HEX[20], 2)
    # Colour lookup: the fridge's HEX 23694C -> 14, an unlisted colour -> 0.
    assert table.instance_ids_of_colours(np.array([[0x23, 0x69, 0x4C], [1, 2, 3]])).tolist() == [14, 0]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            'Semantic stuff\n1,C9C373,"wall",0\n',
            r"row 1: first line must contain 'HM3D Semantic Annotations'",
        ),
        (
            'HM3D Semantic Annotations\n1,C9C37,"wall",0\n',
            r"row 2 field 'HEX': 'C9C37' is not six hex digits",
        ),
        ("HM3D Semantic Annotations\n1,C9C373,wall,0\n", r"row 2: expected id,HEX,\"category\",region"),
        ('HM3D Semantic Annotations\n1,C9C373,"wall",x\n', r"row 2 field 'region'"),
        (
            'HM3D Semantic Annotations\n1,C9C373,"a",0\n1,000001,"b",0\n',
            r"row 3 field 'id': id 1 listed twice",
        ),
        ('HM3D Semantic Annotations\n1,C9C373,"a",0\n2,C9C373,"b",0\n', r"row 3 field 'HEX'.*line 2"),
    ],
)
def test_semantic_table_errors_name_file_and_line(tmp_path, text, expected):
    path = tmp_path / "X.semantic.txt"
    path.write_text(text)
    with pytest.raises(DatasetError, match=r"X\.semantic\.txt " + expected):
        read_semantic_table(path)


@pytest.mark.parametrize("root_depth", [0, 1, 2, 3])
def test_scene_files_are_found_from_any_root_level(scene_folder, root_depth):
    # scene_folder = ROOT/hm3d/val/00800-TEEsavR23oF; roots ROOT, ROOT/hm3d, ROOT/hm3d/val and the folder.
    root = scene_folder.parents[2 - root_depth] if root_depth < 3 else scene_folder
    files = find_scene_files(root, "data/scene_datasets/hm3d/val//00800-TEEsavR23oF/TEEsavR23oF.basis.glb")
    assert files.scene_hash == "TEEsavR23oF"
    assert files.render_glbs == (scene_folder / "TEEsavR23oF.glb",)
    assert files.semantic_txt == scene_folder / "TEEsavR23oF.semantic.txt"


def test_missing_scene_is_one_error_naming_the_hash(tmp_path):
    with pytest.raises(DatasetError, match="no abcDEF.glb or abcDEF.basis.glb"):
        find_scene_files(tmp_path, "hm3d/val/00801-abcDEF/abcDEF.basis.glb")


def test_plain_glb_is_preferred_and_basis_only_scene_explains_both_failures(tmp_path, scene_folder):
    folder = tmp_path / "00800-TEEsavR23oF"
    folder.mkdir()
    writer = GlbWriter()
    writer.json["images"].append({"uri": "t.ktx2", "mimeType": "image/ktx2"})
    writer.json["textures"].append({"extensions": {"KHR_texture_basisu": {"source": 0}}})
    writer.node(
        mesh=writer.mesh(
            [
                {
                    "positions": TRIANGLE,
                    "triangles": [[0, 1, 2]],
                    "uvs": TRIANGLE[:, :2],
                    "material": writer.material(texture=0),
                }
            ]
        )
    )
    writer.write(folder / "TEEsavR23oF.basis.glb")
    files = find_scene_files(tmp_path, "hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb")
    with pytest.raises(DatasetError, match="no readable render mesh: .*Basis Universal"):
        read_render_mesh(files)
    (folder / "TEEsavR23oF.glb").write_bytes((scene_folder / "TEEsavR23oF.glb").read_bytes())
    files = find_scene_files(tmp_path, "hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb")
    assert files.render_glbs[0].name == "TEEsavR23oF.glb"
    assert len(read_render_mesh(files).triangles) > 0


def test_image_goal_rendered_from_its_own_camera_shows_its_target(scene_folder):
    goal = parse_goat_content(goat_content(), "TEEsavR23oF.json.gz").goals[
        "TEEsavR23oF.basis.glb_refrigerator"
    ][0]
    camera = goal.image_goals[1].camera()  # 65 x 49 at (0.55, 1.31, 1.5), facing +z, 30 degrees down
    scene = load_hm3d_scene(find_scene_files(scene_folder, "TEEsavR23oF.basis.glb"))
    view = render(scene.scene_mesh(), camera, np.inf)
    # The optical axis (0, -sin 30, cos 30) reaches the fridge front z = 3.2 after 1.7 / cos 30 = 1.963 m,
    # at height 1.31 - 1.963 sin 30 = 0.33 (inside the fridge's 0..1.8): the centre pixel (24, 32) is the
    # fridge, at z-depth 1.963.
    assert view.rgb.shape == (49, 65, 3)
    assert view.instances[24, 32] == 14
    assert view.depth_mm[24, 32] == round(1000 * 1.7 / np.cos(np.radians(30.0)))  # 1963 mm


def test_instance_boxes_span_each_painted_instance(scene_folder):
    scene = load_hm3d_scene(find_scene_files(scene_folder, "TEEsavR23oF.basis.glb"))
    boxes = instance_boxes(scene.render_mesh.vertices, scene.render_mesh.triangles, scene.triangle_ids)
    # Walls (1), fridge (14, from the palette texture), plant (20, from COLOR_0); the floor is unpainted (0)
    # and the mini fridge (31) is listed in semantic.txt but painted nowhere.
    assert sorted(boxes) == [1, 14, 20]
    np.testing.assert_allclose(boxes[14].bbox_min, FRIDGE_LO, atol=1e-6)
    np.testing.assert_allclose(boxes[14].bbox_max, FRIDGE_HI, atol=1e-6)
    np.testing.assert_allclose(boxes[14].center, [0.55, 0.9, 3.55], atol=1e-6)
    np.testing.assert_allclose(boxes[20].bbox_min, PLANT_LO, atol=1e-6)
    np.testing.assert_allclose(boxes[1].bbox_max, [8.0, 2.5, 4.0], atol=1e-6)
    assert boxes[14].triangles == 10  # five faces, two triangles each


def _semantic(scene_folder) -> SemanticMesh:
    table = read_semantic_table(scene_folder / "TEEsavR23oF.semantic.txt")
    return semantic_mesh(read_glb(scene_folder / "TEEsavR23oF.semantic.glb"), table)


def test_ids_move_to_a_differently_ordered_render_mesh_through_closest_points(scene_folder):
    render = read_glb(scene_folder / "TEEsavR23oF.glb")
    semantic = _semantic(scene_folder)
    direct = render_triangle_ids(
        render, semantic
    )  # same vertices and triangles: the semantic ids as they are
    assert direct.tolist() == semantic_triangle_ids(semantic).tolist()
    # The same surfaces with the triangle order reversed: each render centroid lies on its own semantic
    # triangle (distance 0), so the closest-point transfer must give the same ids.
    reordered = dataclasses.replace(
        semantic,
        triangles=semantic.triangles[::-1].copy(),
        triangle_texture=semantic.triangle_texture[::-1].copy(),
    )
    assert render_triangle_ids(render, reordered).tolist() == direct.tolist()
    # Keep only the fridge's 10 semantic triangles: fridge triangles keep 14; the walls, floor and plant,
    # whose centroids are metres away from the fridge, become unknown.
    fridge = np.flatnonzero(direct == 14)
    only_fridge = dataclasses.replace(
        semantic,
        triangles=semantic.triangles[fridge].copy(),
        triangle_texture=semantic.triangle_texture[fridge].copy(),
    )
    transferred = render_triangle_ids(render, only_fridge)
    assert set(np.flatnonzero(transferred == 14)) == set(fridge)
    assert set(np.unique(transferred)) == {0, 14}


def test_texture_shading_reads_the_pipeline_hits_convention(scene_folder):
    render = read_glb(scene_folder / "TEEsavR23oF.glb")
    fridge_front = int(
        np.flatnonzero(render.triangle_texture == 1)[0]
    )  # triangle (top-left, top-right, bottom-right)
    # Centroid (1/3, 1/3) of UVs (0, 0), (1, 0), (1, 1) is (2/3, 1/3): column floor(4/3) = 1, row
    # floor(2/3) = 0 -> green. A miss carries the triangle count and comes out black.
    hits = SimpleNamespace(
        triangle=np.array([fridge_front, len(render.triangles)]),
        barycentric=np.full((2, 2), 1.0 / 3.0, dtype=np.float32),
    )
    rgb = TextureShading(render, texture_filter="nearest").shade(hits)
    assert rgb.tolist() == [QUADRANTS[0, 1].tolist(), [0, 0, 0]]
