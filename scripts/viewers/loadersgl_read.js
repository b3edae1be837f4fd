// Reads a tileset with loaders.gl's 3D Tiles loader (@loaders.gl/3d-tiles, in Node): the
// tileset JSON, then every tile's content (glb) as loaders.gl parses it for its viewers.
// Prints one JSON object: per tile its URL, depth, refine, geometric error, transform, the
// vertex and triangle counts of its parsed glTF, and its feature IDs (EXT_mesh_features: how
// many vertices have each) with the property table they index (EXT_structural_metadata: its
// rows' code and name) where it has them; the totals. A failure exits with status 2 and
// says why on stderr. Node modules from build/tiles-readers (scripts/bootstrap.sh).
//   node scripts/viewers/loadersgl_read.js http://127.0.0.1:PORT/tileset/tileset.json
const path = require("path");
const readers = path.resolve(__dirname, "..", "..", "build", "tiles-readers", "node_modules");
const {load} = require(path.join(readers, "@loaders.gl", "core"));
const {Tiles3DLoader} = require(path.join(readers, "@loaders.gl", "3d-tiles"));

function counts(gltf) {  // vertices and triangles of a parsed glTF
  let vertices = 0, triangles = 0;
  for (const mesh of gltf.meshes || []) {
    for (const primitive of mesh.primitives) {
      const values = primitive.attributes.POSITION.value;
      vertices += values.length / 3;
      triangles += (primitive.indices ? primitive.indices.value.length : values.length / 3) / 3;
    }
  }
  return {vertices, triangles};
}

function features(gltf) {  // {feature ID: vertices} and the table's rows, as loaders.gl decodes
  const ids = {};
  let table = null;
  for (const mesh of gltf.meshes || []) {
    for (const primitive of mesh.primitives) {
      const ext = (primitive.extensions || {}).EXT_mesh_features;
      for (const set of (ext && ext.featureIds) || []) {
        for (const id of Object.values(set.data || {})) ids[id] = (ids[id] || 0) + 1;
      }
    }
  }
  const meta = (gltf.extensions || {}).EXT_structural_metadata
    || ((gltf.json || {}).extensions || {}).EXT_structural_metadata;
  const rows = meta && meta.propertyTables && meta.propertyTables[0];
  if (rows) {
    const column = (name) => Array.from((rows.properties[name] || {}).data || []);
    table = {count: rows.count, code: column("code"), name: column("name")};
  }
  return Object.keys(ids).length || table ? {featureIds: ids, propertyTable: table} : {};
}

async function main(url) {
  const options = {worker: false, "3d-tiles": {loadGLTF: true}};
  const tileset = await load(url, Tiles3DLoader, options);
  const tiles = [];
  async function walk(tile, depth) {
    const content = await load(tile.contentUrl, Tiles3DLoader, options);
    if (content.type !== "glTF" || !content.gltf) {
      throw new Error(`${tile.contentUrl}: loaded as ${content.type}, not glTF`);
    }
    tiles.push({url: tile.contentUrl, depth, refine: tile.refine,
                geometricError: tile.lodMetricValue, transform: tile.transform || null,
                ...counts(content.gltf), ...features(content.gltf)});
    for (const child of tile.children || []) {
      await walk(child, depth + 1);
    }
  }
  await walk(tileset.root, 0);
  console.log(JSON.stringify({
    version: tileset.asset && tileset.asset.version, geometricError: tileset.lodMetricValue,
    tiles, vertices: tiles.reduce((s, t) => s + t.vertices, 0),
    triangles: tiles.reduce((s, t) => s + t.triangles, 0)}));
}

main(process.argv[2]).catch((err) => { console.error(String(err && err.stack || err)); process.exit(2); });
