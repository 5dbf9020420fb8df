import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { DRACOLoader } from 'three/addons/loaders/DRACOLoader.js';
import { KTX2Loader } from 'three/addons/loaders/KTX2Loader.js';
import { MeshoptDecoder } from 'three/addons/libs/meshopt_decoder.module.js';
import { VRMLoaderPlugin, VRMUtils } from '@pixiv/three-vrm';

/**
 * Reads glTF 2.0 avatars in the forms exporters write them: GLB or glTF, VRM 0.x and 1.0
 * (`@pixiv/three-vrm`), and the compression extensions, all with three.js's own decoders from
 * npm, served by the bridge (no CDN, works offline):
 *
 * | extension | decoder |
 * | --- | --- |
 * | `EXT_meshopt_compression`, `KHR_mesh_quantization` | `libs/meshopt_decoder.module.js` (wasm inlined) |
 * | `KHR_draco_mesh_compression` | `libs/draco/gltf/` (wasm, in a worker) |
 * | `KHR_texture_basisu` (KTX2) | `libs/basis/` transcoder (wasm, in a worker) |
 * | `EXT_texture_webp`, `EXT_texture_avif` | the browser's image decoder |
 *
 * One loader serves every model the page shows; its decoders start on first use.
 */
export class ModelLoader {

	/** Where the bridge serves three.js's example libraries (viewer/node_modules/three). */
	static LIBS = '/node_modules/three/examples/jsm/libs/';

	/** File name endings the page can load. */
	static SUFFIXES = [ '.glb', '.gltf', '.vrm' ];

	/**
	 * @param {import('three').WebGLRenderer} renderer tells the KTX2 transcoder which GPU
	 *   formats it may target.
	 */
	constructor( renderer ) {

		this.draco = new DRACOLoader().setDecoderPath( `${ ModelLoader.LIBS }draco/gltf/` );
		this.ktx2 = new KTX2Loader().setTranscoderPath( `${ ModelLoader.LIBS }basis/` ).detectSupport( renderer );
		this.gltf = new GLTFLoader()
			.setDRACOLoader( this.draco )
			.setKTX2Loader( this.ktx2 )
			.setMeshoptDecoder( MeshoptDecoder );
		this.gltf.register( ( parser ) => new VRMLoaderPlugin( parser ) );

	}

	/**
	 * Whether a file name has one of the endings the page loads (`.glb`, `.gltf`, `.vrm`).
	 *
	 * @param {string} name
	 * @returns {boolean}
	 */
	static accepts( name ) {

		const lower = name.toLowerCase().replace( /[?#].*$/, '' );
		return ModelLoader.SUFFIXES.some( ( suffix ) => lower.endsWith( suffix ) );

	}

	/**
	 * Parses a model.
	 *
	 * @param {ArrayBuffer} data the file's bytes.
	 * @param {string} base URL that relative buffer and image URIs resolve against.
	 * @returns {Promise<{scene: import('three').Object3D, vrm: object|null}>} the model's root;
	 *   `vrm` is the `@pixiv/three-vrm` VRM when the file is one (0.x turned to face +Z like 1.0).
	 * @throws {Error} with a message that says why the file cannot be shown.
	 */
	async parse( data, base ) {

		const head = new Uint8Array( data, 0, Math.min( 4, data.byteLength ) );
		const magic = String.fromCharCode( ...head );
		if ( magic !== 'glTF' && ! looksLikeJson( data ) ) {

			throw new Error( 'not a glTF file (neither a GLB nor glTF JSON)' );

		}

		let gltf;
		try {

			gltf = await this.gltf.parseAsync( data, base );

		} catch ( error ) {

			throw new Error( explain( error ) );

		}

		const vrm = gltf.userData.vrm ?? null;
		if ( vrm ) {

			// VRM 0.x models face -Z; turn them to +Z like VRM 1.0 so framing and poses agree.
			VRMUtils.rotateVRM0( vrm );
			// VRoid exports carry unused vertices and one skeleton per mesh; trimming them is
			// what three-vrm advises and it shortens every frame's skinning.
			VRMUtils.removeUnnecessaryVertices( vrm.scene );
			VRMUtils.combineSkeletons( vrm.scene );
			vrm.scene.traverse( ( object ) => {

				// Spring bones and expressions move vertices outside the bind-pose bounds.
				object.frustumCulled = false;

			} );
			return { scene: vrm.scene, vrm };

		}

		return { scene: gltf.scene, vrm: null };

	}

}

/**
 * @param {ArrayBuffer} data
 * @returns {boolean} the bytes start (after white space) with `{`.
 */
function looksLikeJson( data ) {

	const bytes = new Uint8Array( data, 0, Math.min( 64, data.byteLength ) );
	for ( const byte of bytes ) {

		if ( byte === 0x20 || byte === 0x0a || byte === 0x0d || byte === 0x09 || byte === 0xef || byte === 0xbb || byte === 0xbf ) continue;
		return byte === 0x7b;

	}

	return false;

}

/**
 * A loader error in words a user can act on.
 *
 * @param {unknown} error
 * @returns {string}
 */
function explain( error ) {

	const text = String( error?.message ?? error ).replace( /^THREE\.GLTFLoader: /, '' );
	const unknown = /Unknown extension "([^"]+)"/.exec( text );
	if ( unknown ) return `it needs the glTF extension ${ unknown[ 1 ] }, which this viewer does not support`;
	if ( /Failed to fetch|404|Failed to load buffer/.test( text ) ) return `a file it refers to could not be loaded (${ text }); a .gltf with separate .bin or image files must be opened by URL, not dropped`;
	if ( /Unsupported asset|version/i.test( text ) ) return `${ text } (only glTF 2.0 is supported)`;
	return text;

}
