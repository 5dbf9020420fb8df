import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { RoomEnvironment } from 'three/addons/environments/RoomEnvironment.js';
import { ModelLoader } from './ModelLoader.js';
import { Posture } from './Posture.js';

/**
 * Whether this browser's WebGL is a software rasteriser, read from a throwaway context.
 *
 * @returns {boolean}
 */
function softwareRenderer() {

	const gl = document.createElement( 'canvas' ).getContext( 'webgl2' );
	if ( ! gl ) return false;
	const info = gl.getExtension( 'WEBGL_debug_renderer_info' );
	const name = info ? gl.getParameter( info.UNMASKED_RENDERER_WEBGL ) : gl.getParameter( gl.RENDERER );
	gl.getExtension( 'WEBGL_lose_context' )?.loseContext();
	return /swiftshader|llvmpipe|softpipe|software/i.test( String( name ) );

}

/**
 * The 3-D view: renderer, scene, lights, orbit camera and the loaded glTF model.
 *
 * Lighting is a three-point portrait setup (warm key from the upper left, cool fill from the right,
 * rim light from behind) over a dim room environment for image-based reflections, with ACES
 * filmic tone mapping, so skin-like PBR materials read well without a texture. MToon (VRM)
 * materials are toon-shaded from the direct lights alone and carry their own shade colour, so
 * for them the lights are scaled down to about one key light's worth and tone mapping is off
 * (ACES would desaturate the flat colours the artist chose); see {@link FaceView#light}.
 */
export class FaceView {

	/**
	 * @param {HTMLElement} container element the canvas fills.
	 */
	constructor( container ) {

		/** @type {HTMLElement} */
		this.container = container;

		/** @type {boolean} WebGL runs on the CPU (SwiftShader, llvmpipe): no GPU to spare. */
		this.software = softwareRenderer();
		// Multisampling costs a software rasteriser several times the pixels; without it the
		// page stays responsive (audio fetches, the frame stream) on a machine with no GPU.
		this.renderer = new THREE.WebGLRenderer( { antialias: ! this.software } );
		this.renderer.setPixelRatio( this.software ? 1 : Math.min( window.devicePixelRatio, 2 ) );
		this.renderer.toneMapping = THREE.ACESFilmicToneMapping;
		this.renderer.toneMappingExposure = 1.0;
		this.renderer.outputColorSpace = THREE.SRGBColorSpace;
		container.appendChild( this.renderer.domElement );

		this.scene = new THREE.Scene();
		this.scene.background = new THREE.Color( 0x1d2127 );

		const environment = new RoomEnvironment();
		const pmrem = new THREE.PMREMGenerator( this.renderer );
		this.scene.environment = pmrem.fromScene( environment, 0.04 ).texture;
		this.scene.environmentIntensity = 0.35;
		environment.dispose();
		pmrem.dispose();

		this.camera = new THREE.PerspectiveCamera( 30, 1, 0.01, 100 );
		this.camera.position.set( 0, 0, 3 );

		this.controls = new OrbitControls( this.camera, this.renderer.domElement );
		this.controls.enableDamping = true;

		/** @type {THREE.Group} lights follow the camera so the face stays lit as it orbits. */
		this.rig = new THREE.Group();
		const key = new THREE.DirectionalLight( 0xfff1e0, 2.4 );
		key.position.set( - 2, 2.5, 3 );
		const fill = new THREE.DirectionalLight( 0xdfe8ff, 0.9 );
		fill.position.set( 3, 0.5, 2 );
		const rim = new THREE.DirectionalLight( 0xffffff, 1.6 );
		rim.position.set( 0.5, 2, - 3 );
		this.rig.add( key, fill, rim );
		this.camera.add( this.rig );
		this.scene.add( this.camera );
		const hemisphere = new THREE.HemisphereLight( 0xf0f4ff, 0x302820, 0.5 );
		this.scene.add( hemisphere );

		this.lights = { key, fill, rim, hemisphere };
		/** @type {ModelLoader} */
		this.loader = new ModelLoader( this.renderer );
		/** @type {THREE.Object3D|null} */
		this.model = null;
		/** @type {object|null} the three-vrm VRM when the model is one. */
		this.vrm = null;
		/** @type {Posture|null} */
		this.posture = null;
		/** @type {boolean} frame the whole model instead of the face (`?frame=body`). */
		this.whole = false;

		this.resize = this.resize.bind( this );
		window.addEventListener( 'resize', this.resize );
		this.resize();

	}

	/**
	 * Downloads a glTF/GLB file, retrying with growing pauses (1, 2, 4, 8, 8 s) when the transfer
	 * fails or the server answers 5xx: a large model over a busy connection, or a server still
	 * building its default face. A 4xx answer fails at once.
	 * Start it early: before the renderer exists, the download does not compete with shader
	 * compilation for the CPU.
	 *
	 * @param {string} url
	 * @param {object} [options]
	 * @param {number} [options.attempts=6]
	 * @param {(attempt: number, error: Error) => void} [options.onRetry] told before each retry.
	 * @returns {Promise<ArrayBuffer>}
	 */
	static async fetchModel( url, { attempts = 6, onRetry = () => {} } = {} ) {

		for ( let attempt = 1; ; attempt ++ ) {

			try {

				const response = await fetch( url );
				if ( ! response.ok ) {

					const error = new Error( `HTTP ${ response.status } ${ response.statusText }` );
					// A 4xx will not change on retry (no such model, no permission).
					error.final = response.status < 500;
					throw error;

				}

				return await response.arrayBuffer();

			} catch ( error ) {

				if ( error.final || attempt >= attempts ) throw error;
				onRetry( attempt, error );
				await new Promise( ( resolve ) => setTimeout( resolve, 1000 * Math.min( 2 ** ( attempt - 1 ), 8 ) ) );

			}

		}

	}

	/**
	 * Parses a glTF/GLB/VRM model, replaces the current one with it, lowers the arms of a
	 * humanoid in a T-pose and frames the camera on the face.
	 *
	 * @param {ArrayBuffer} data the file's bytes.
	 * @param {string} url where it came from (external buffers and textures resolve against it).
	 * @returns {Promise<THREE.Object3D>} the model's root.
	 * @throws {Error} saying why the file cannot be shown; the current model stays.
	 */
	async show( data, url ) {

		const base = new URL( url, location.href ).href.replace( /[^/]*$/, '' );
		const { scene, vrm } = await this.loader.parse( data, base );
		if ( this.model ) this.scene.remove( this.model );
		this.model = scene;
		this.vrm = vrm;
		this.scene.add( this.model );
		this.posture = new Posture( this.model, vrm );
		this.posture.relaxArms();
		// three-vrm copies the normalized pose onto the raw bones in update().
		vrm?.update( 0 );
		this.light( this.model );
		this.frame( this.model );
		return this.model;

	}

	/**
	 * Sets the lights and tone mapping for the model's materials: PBR as built in the
	 * constructor, MToon with a single-key balance (the MToon shader adds the lights up and
	 * toon-steps them; the full rig would burn its lit side white) and no tone mapping.
	 *
	 * @param {THREE.Object3D} object
	 */
	light( object ) {

		let toon = false;
		object.traverse( ( child ) => {

			for ( const material of [ child.material ].flat() ) if ( material?.isMToonMaterial ) toon = true;

		} );
		const scale = toon ? 0.45 : 1.0;
		this.lights.key.intensity = 2.4 * scale;
		this.lights.fill.intensity = 0.9 * scale;
		this.lights.rim.intensity = 1.6 * scale;
		this.lights.hemisphere.intensity = toon ? 0.9 : 0.5;
		this.renderer.toneMapping = toon ? THREE.NoToneMapping : THREE.ACESFilmicToneMapping;
		this.toon = toon;

	}

	/**
	 * Downloads and shows a model (`fetchModel` then `show`).
	 *
	 * @param {string} url
	 * @returns {Promise<THREE.Object3D>} the model's root.
	 */
	async load( url ) {

		return this.show( await FaceView.fetchModel( url ), url );

	}

	/**
	 * The part of a model worth framing: the meshes that carry morph targets (the face, on a
	 * full-body avatar), cut to the top when much taller than wide (a head on a neck). When
	 * those meshes are the whole body (one skinned mesh), the head bone places a head-sized box
	 * instead (a head is about an eighth of a standing figure).
	 *
	 * @param {THREE.Object3D} object
	 * @param {THREE.Object3D|null} [headBone]
	 * @returns {THREE.Box3}
	 */
	static faceBox( object, headBone = null ) {

		const box = new THREE.Box3();
		object.updateWorldMatrix( true, true );
		object.traverse( ( child ) => {

			if ( child.isMesh && child.morphTargetInfluences?.length ) box.expandByObject( child );

		} );
		const whole = new THREE.Box3().setFromObject( object );
		if ( box.isEmpty() ) box.copy( whole );
		const figure = whole.max.y - whole.min.y;
		if ( headBone && figure > 0 && box.max.y - box.min.y > 0.4 * figure ) {

			// Head and neck with a little of the shoulders, as a portrait shows them.
			const head = figure / 8;
			const centre = headBone.getWorldPosition( new THREE.Vector3() );
			centre.y += 0.2 * head;
			return new THREE.Box3().setFromCenterAndSize( centre, new THREE.Vector3( 1.0 * head, 1.5 * head, 0.9 * head ) );

		}

		const width = box.max.x - box.min.x;
		// A face is about 1.2 times as tall as wide (crown to chin over ear to ear).
		if ( width > 0 && box.max.y - box.min.y > 1.4 * width ) box.min.y = box.max.y - 1.3 * width;
		return box;

	}

	/**
	 * Points the orbit camera at a model's face (or, with {@link FaceView#whole}, the whole
	 * model) so it fills most of the view, seen from the front (+Z).
	 *
	 * @param {THREE.Object3D} object
	 */
	frame( object ) {

		const box = this.whole ? new THREE.Box3().setFromObject( object ) : FaceView.faceBox( object, this.posture?.headBone ?? null );
		if ( box.isEmpty() ) return;
		const center = box.getCenter( new THREE.Vector3() );
		const size = box.getSize( new THREE.Vector3() );
		const radius = Math.max( size.length() / 2, 1e-3 );
		const fov = THREE.MathUtils.degToRad( this.camera.fov );
		// Fit the bounding sphere vertically, and horizontally on narrow (portrait) screens.
		const fit = Math.min( fov, 2 * Math.atan( Math.tan( fov / 2 ) * this.camera.aspect ) );
		const distance = radius / Math.sin( fit / 2 ) * 0.85;
		this.camera.position.set( center.x, center.y + radius * 0.05, center.z + distance );
		this.camera.near = distance / 100;
		this.camera.far = distance * 100;
		this.camera.updateProjectionMatrix();
		this.controls.target.copy( center );
		this.controls.minDistance = radius * 0.5;
		this.controls.maxDistance = distance * 4;
		this.controls.update();

	}

	/** Matches the canvas to its container (the page fills the window). */
	resize() {

		const width = this.container.clientWidth || window.innerWidth;
		const height = this.container.clientHeight || window.innerHeight;
		this.renderer.setSize( width, height );
		this.camera.aspect = width / height;
		this.camera.updateProjectionMatrix();

	}

	/**
	 * Advances the orbit camera (its damping) and draws when anything changed.
	 *
	 * @param {boolean} [force=false] draw even if the camera did not move (the face did).
	 * @returns {boolean} whether a frame was drawn.
	 */
	render( force = false ) {

		const moved = this.controls.update();
		if ( ! moved && ! force ) return false;
		this.renderer.render( this.scene, this.camera );
		return true;

	}

}
