/**
 * Writes compressed copies of a GLB/VRM file, the way users' exporters and pipelines make them:
 *
 *   node viewer/tools/compress.mjs IN.glb OUT.glb meshopt|draco|webp|ktx2
 *
 * - `meshopt`: EXT_meshopt_compression over KHR_mesh_quantization (what gltfpack -cc and VRoid
 *   exports through it produce).
 * - `draco`: KHR_draco_mesh_compression.
 * - `webp`: textures re-encoded as WebP (EXT_texture_webp).
 * - `ktx2`: textures as KTX2 with Basis Universal UASTC (KHR_texture_basisu).
 *
 * glTF Transform drops extensions it does not know; a VRM file's `VRM` / `VRMC_*` extensions are
 * copied from the input onto the output, which is sound because no step here adds, removes or
 * reorders nodes, meshes or materials (checked: the node names must agree).
 *
 * Used by dev-tools/make_test_avatars.py; the packages are the viewer's devDependencies, locked
 * in viewer/package-lock.json.
 */
import fs from 'node:fs';
import { NodeIO } from '@gltf-transform/core';
import { ALL_EXTENSIONS } from '@gltf-transform/extensions';
import { draco, meshopt, textureCompress } from '@gltf-transform/functions';
import draco3d from 'draco3dgltf';
import { MeshoptEncoder } from 'meshoptimizer';
import sharp from 'sharp';
import { ktx2 } from 'ktx2-encoder/gltf-transform';

const [ input, output, method ] = process.argv.slice( 2 );
if ( ! input || ! output || ! [ 'meshopt', 'draco', 'webp', 'ktx2' ].includes( method ) ) {

	console.error( 'usage: node compress.mjs IN.glb OUT.glb meshopt|draco|webp|ktx2' );
	process.exit( 2 );

}

await MeshoptEncoder.ready;
const io = new NodeIO().registerExtensions( ALL_EXTENSIONS ).registerDependencies( {
	'draco3d.encoder': await draco3d.createEncoderModule(),
	'draco3d.decoder': await draco3d.createDecoderModule(),
	'meshopt.encoder': MeshoptEncoder,
} );

const source = fs.readFileSync( input );
const document = await io.readBinary( new Uint8Array( source ) );
if ( method === 'meshopt' ) await document.transform( meshopt( { encoder: MeshoptEncoder, level: 'medium' } ) );
if ( method === 'draco' ) await document.transform( draco( { method: 'edgebreaker' } ) );
if ( method === 'webp' ) await document.transform( textureCompress( { encoder: sharp, targetFormat: 'webp', quality: 85 } ) );
if ( method === 'ktx2' ) {

	const decode = async ( bytes ) => {

		const { data, info } = await sharp( bytes ).ensureAlpha().raw().toBuffer( { resolveWithObject: true } );
		return { width: info.width, height: info.height, data: new Uint8Array( data ) };

	};
	await document.transform( ktx2( { isUASTC: true, generateMipmap: true, imageDecoder: decode } ) );

}

let bytes = await io.writeBinary( document );
bytes = carryVrm( source, bytes );
fs.writeFileSync( output, bytes );
console.log( `${ output }: ${ bytes.byteLength } bytes (${ method }, from ${ source.byteLength })` );

/** The GLB's JSON chunk and the rest of the file. */
function splitGlb( glb ) {

	const view = new DataView( glb.buffer, glb.byteOffset, glb.byteLength );
	const length = view.getUint32( 12, true );
	const json = JSON.parse( new TextDecoder().decode( glb.subarray( 20, 20 + length ) ) );
	return { json, rest: glb.subarray( 20 + length ) };

}

/** Copies VRM extensions from the original file onto the compressed one. */
function carryVrm( original, compressed ) {

	const before = splitGlb( new Uint8Array( original ) ).json;
	const vrmNames = Object.keys( before.extensions ?? {} ).filter( ( name ) => name === 'VRM' || name.startsWith( 'VRMC_' ) );
	if ( vrmNames.length === 0 ) return compressed;
	const { json, rest } = splitGlb( compressed );
	const names = ( list ) => ( list ?? [] ).map( ( node ) => node.name ?? '' ).join( '\n' );
	if ( names( before.nodes ) !== names( json.nodes ) || ( before.materials ?? [] ).length !== ( json.materials ?? [] ).length ) {

		throw new Error( 'nodes or materials changed order; the VRM extensions would point at the wrong ones' );

	}

	json.extensions = json.extensions ?? {};
	for ( const name of vrmNames ) json.extensions[ name ] = before.extensions[ name ];
	( before.materials ?? [] ).forEach( ( material, i ) => {

		for ( const [ name, value ] of Object.entries( material.extensions ?? {} ) ) {

			if ( name.startsWith( 'VRMC_' ) ) {

				json.materials[ i ].extensions = { ...( json.materials[ i ].extensions ?? {} ), [ name ]: value };

			}

		}

	} );
	json.extensionsUsed = [ ...new Set( [ ...( json.extensionsUsed ?? [] ), ...( before.extensionsUsed ?? [] ) ] ) ];
	let text = new TextEncoder().encode( JSON.stringify( json ) );
	const padded = new Uint8Array( Math.ceil( text.length / 4 ) * 4 ).fill( 0x20 );
	padded.set( text );
	text = padded;
	const out = new Uint8Array( 20 + text.length + rest.length );
	const view = new DataView( out.buffer );
	view.setUint32( 0, 0x46546c67, true );
	view.setUint32( 4, 2, true );
	view.setUint32( 8, out.length, true );
	view.setUint32( 12, text.length, true );
	view.setUint32( 16, 0x4e4f534a, true );
	out.set( text, 20 );
	out.set( rest, 20 + text.length );
	return out;

}
