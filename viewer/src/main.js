/**
 * The emomorph viewer page: loads a glTF face, connects to the bridge's frame stream for one
 * agent, and drives the face's morph targets at the screen's refresh rate.
 *
 * Query parameters (docs/VIEWER.md):
 * - `model`: glTF/GLB/VRM URL (default `/models/face.glb`, the bridge's default face). A file
 *   dropped on the page (or chosen with "open model") replaces it, read locally, never uploaded.
 * - `agent`: agent id (default: the first active agent from `GET /agents`, else `default`).
 * - `profile`: `emotion`, `arkit` or `vrm` (default: guessed from the model's target names).
 * - `token`: passed on to the WebSocket URL when the bridge asks for one.
 * - `audio=1`: start with audio playback on (the browser may still wait for a click).
 * - `hud=0`: hide the overlay (for embedding).
 * - `frame=body`: frame the whole model instead of the face.
 * - `pose=name:weight,…`: show a still expression (morph targets by name, weights 0..1) and do
 *   not connect; for documentation images, thumbnails and checking a model's targets.
 * - `mqtt=ws://HOST:PORT`: take frames from a broker's MQTT-over-WebSocket listener (a bridge
 *   running `--mqtt-frames`) instead of the bridge's `/ws`; `prefix` sets the topic prefix.
 *
 * Test hook: `window.emomorph` (see the object built at the end of this file).
 */
import { AudioSync } from './AudioSync.js';
import { FaceView } from './FaceView.js';
import { FrameStream } from './FrameStream.js';
import { FrameTimeline } from './FrameTimeline.js';
import { Hud } from './Hud.js';
import { ModelLoader } from './ModelLoader.js';
import { MorphDriver } from './MorphDriver.js';
import { MqttFrameStream } from './MqttFrameStream.js';
import { VrmDriver } from './VrmDriver.js';

const DEFAULT_MODEL = '/models/face.glb';
const DEFAULT_AGENT = 'default';
/** How often the agent selector asks the bridge for active agents, milliseconds. */
const AGENT_POLL_MS = 10000;
/** Smallest weight change that is worth a redraw. */
const REDRAW_EPSILON = 1e-4;
/**
 * Values a frame's `pose` adds behind the weights in the playout buffer: head and eyes
 * quaternions (x, y, z, w each), interpolated with the weights and renormalised (nlerp).
 */
const POSE_WIDTH = 8;
/** How long a VRM keeps being updated and drawn after its last change (spring bones settle). */
const SETTLE_S = 1.5;

const params = new URLSearchParams( location.search );
let modelUrl = params.get( 'model' ) || DEFAULT_MODEL;
// Start the download first; the renderer is created once it is done (see createView()).
const hud = new Hud( document.getElementById( 'hud' ) );
const modelData = FaceView.fetchModel( modelUrl, {
	onRetry: ( attempt ) => hud.setState( `loading model (retry ${ attempt })` ),
} );
modelData.catch( () => {} ); // handled in start(); avoids an unhandled rejection before then
if ( params.get( 'hud' ) === '0' ) document.getElementById( 'hud' ).hidden = true;
/** @type {FaceView|null} created once the model is downloaded (see start()). */
let view = null;
const timeline = new FrameTimeline();
const audio = new AudioSync( { token: params.get( 'token' ) ?? '' } );

/** @type {MorphDriver|VrmDriver|null} */
let driver = null;
/** True once a frame of the current rig carried a `pose` (so bones are driven from then on). */
let poseSeen = false;
/** True once a frame of the current rig carried `pose.eyes`. */
let eyesSeen = false;
/** @type {Float32Array} the last frame's pose as pushed (for quaternion hemisphere checks). */
const lastPose = new Float32Array( [ 0, 0, 0, 1, 0, 0, 0, 1 ] );
/** Page time until which a VRM keeps updating after a change (spring bones), seconds. */
let settleUntil = 0;
let lastAnimate = 0;
let firstDrawn = false;
/** Time spent in the animation callback and how many callbacks drew (for benchmarks). */
const cost = { frames: 0, drawn: 0, ms: 0 };
/** @type {FrameStream|null} */
let stream = null;
let agent = params.get( 'agent' ) || '';
let profile = params.get( 'profile' ) || '';
/** @type {object|null} */
let lastSentence = null;
let framesReceived = 0;
let modelReady = false;
/** True when showing a `?pose=` still instead of a stream. */
let posed = false;
/** True while `emomorph.pause()` holds the face still (frames keep arriving and are dropped). */
let paused = false;
/** @type {string|null} the utterance the face showed at the last animation frame. */
let shownUtterance = null;
let needsRedraw = true;
/** @type {Float32Array} the weights last written to the model. */
let shown = new Float32Array( 0 );

/**
 * Parses `?pose=angry:1,mouthOpen:0.3` into names and weights (bad entries are skipped).
 *
 * @param {string} text
 * @returns {{names: string[], weights: number[]}}
 */
function parsePose( text ) {

	const names = [];
	const weights = [];
	for ( const item of text.split( ',' ) ) {

		const [ name, value = '1' ] = item.split( ':' );
		const weight = Number( value );
		if ( name && Number.isFinite( weight ) ) {

			names.push( name.trim() );
			weights.push( Math.min( Math.max( weight, 0 ), 1 ) );

		}

	}

	return { names, weights };

}

/**
 * Reads the bridge's list of active agents; tolerates `["a", …]`, `[{"agent": "a"}, …]` and
 * `{"agents": […]}`.
 *
 * @returns {Promise<string[]>}
 */
async function fetchAgents() {

	try {

		const response = await fetch( '/agents', { headers: { Accept: 'application/json' } } );
		if ( ! response.ok ) return [];
		const body = await response.json();
		const list = Array.isArray( body ) ? body : ( Array.isArray( body?.agents ) ? body.agents : [] );
		return list
			.map( ( item ) => ( typeof item === 'string' ? item : item?.agent ?? item?.id ?? item?.name ) )
			.filter( ( name ) => typeof name === 'string' && name.length > 0 );

	} catch {

		return [];

	}

}

/**
 * @param {string} agentId
 * @returns {string}
 */
function streamUrl( agentId ) {

	const scheme = location.protocol === 'https:' ? 'wss:' : 'ws:';
	const query = new URLSearchParams();
	if ( profile ) query.set( 'profile', profile );
	if ( params.get( 'token' ) ) query.set( 'token', params.get( 'token' ) );
	const suffix = query.toString() ? `?${ query }` : '';
	return `${ scheme }//${ location.host }/ws/${ encodeURIComponent( agentId ) }${ suffix }`;

}

/**
 * Connects (or reconnects) the frame stream to an agent.
 *
 * @param {string} agentId
 */
function watch( agentId ) {

	stream?.close();
	agent = agentId;
	const url = new URL( location.href );
	url.searchParams.set( 'agent', agentId );
	history.replaceState( null, '', url );
	timeline.reset( 0, 30 );
	stream = params.get( 'mqtt' )
		? new MqttFrameStream( { url: params.get( 'mqtt' ), agent: agentId, prefix: params.get( 'prefix' ) || 'eca' } )
		: new FrameStream( { url: streamUrl( agentId ), targets: driver ? driver.targetNames : [] } );
	poseSeen = false;
	eyesSeen = false;
	stream.addEventListener( 'state', ( event ) => {

		const { state, retryIn, closeReason } = event.detail;
		hud.setState( state, retryIn );
		if ( closeReason ) hud.showMessage( `The bridge closed the connection: ${ closeReason }`, 'closed' );
		else if ( hud.messageBox.dataset.kind === 'closed' ) hud.showMessage( null );

	} );
	stream.addEventListener( 'rig', ( event ) => onRig( event.detail ) );
	stream.addEventListener( 'frame', ( event ) => {

		const frame = event.detail;
		if ( hud.messageBox.dataset.kind === 'closed' ) hud.showMessage( null );
		const packed = packFrame( frame );
		if ( timeline.push( frame.seq, frame.t, frame.utterance ?? null, packed, performance.now() / 1000 ) ) framesReceived ++;

	} );
	stream.addEventListener( 'sentence', ( event ) => {

		lastSentence = event.detail;
		hud.setSentence( event.detail );
		// Announced ahead of the face: have its clip ready when the face gets there.
		audio.prepare( agent, event.detail.utterance );

	} );
	stream.connect();

}

/**
 * A frame's weights followed by its pose (identity rotations when it has none), for the
 * playout buffer. Each quaternion is flipped into the hemisphere of the previous one so that
 * interpolating between frames takes the short way round.
 *
 * @param {{weights: number[], pose?: {head?: number[], eyes?: number[]}}} frame
 * @returns {Float32Array}
 */
function packFrame( frame ) {

	const n = frame.weights.length;
	const packed = new Float32Array( n + POSE_WIDTH );
	packed.set( frame.weights );
	const pose = frame.pose && typeof frame.pose === 'object' ? frame.pose : null;
	[ pose?.head, pose?.eyes ].forEach( ( q, k ) => {

		const valid = Array.isArray( q ) && q.length === 4 && q.every( Number.isFinite );
		const value = valid ? q : [ 0, 0, 0, 1 ];
		if ( valid ) poseSeen = true;
		if ( valid && k === 1 ) eyesSeen = true;
		const dot = value.reduce( ( sum, v, i ) => sum + v * lastPose[ 4 * k + i ], 0 );
		const sign = dot < 0 ? - 1 : 1;
		for ( let i = 0; i < 4; i ++ ) {

			packed[ n + 4 * k + i ] = sign * value[ i ];
			lastPose[ 4 * k + i ] = sign * value[ i ];

		}

	} );
	return packed;

}

/**
 * @param {{profile: string, fps: number, targets: string[], unmatched?: string[], missing?: string[]}} rig
 */
function onRig( rig ) {

	timeline.reset( rig.targets.length + POSE_WIDTH, rig.fps );
	shown = new Float32Array( rig.targets.length + POSE_WIDTH ).fill( - 1 );
	if ( ! driver ) return;
	driver.neutral();
	const { bound } = driver.bind( rig.targets );
	hud.setRig( rig, bound );
	if ( driver.targetNames.length > 0 && bound.length === 0 ) {

		// After a hello the rig holds only the names the bridge matched (none here); `missing` then
		// lists what the profile would drive.
		const wanted = rig.targets.length > 0 ? rig.targets : ( rig.missing ?? [] );
		const sample = wanted.slice( 0, 6 ).join( ', ' ) + ( wanted.length > 6 ? ', …' : '' );
		hud.showMessage(
			`This model has none of the rig's morph targets, so the face cannot move. `
			+ `Profile "${ rig.profile }" drives: ${ sample || '(nothing)' }. `
			+ `The model has: ${ driver.targetNames.slice( 0, 6 ).join( ', ' ) }${ driver.targetNames.length > 6 ? ', …' : '' }.`,
			'no-targets' );

	} else if ( driver.targetNames.length > 0 ) {

		hud.showMessage( null );

	}

	needsRedraw = true;

}

/** Per screen refresh: interpolate, apply, draw. */
/**
 * Seconds the face is into an utterance now (by the playout clock), or null if it is not shown.
 *
 * @param {string|null} utterance
 * @returns {number|null}
 */
function faceElapsed( utterance ) {

	const start = utterance === null ? undefined : timeline.utteranceStarts.get( utterance );
	const t = timeline.playoutTime( performance.now() / 1000 );
	return start === undefined || t === null ? null : t - start;

}

function animate() {

	const started = performance.now();
	const now = started / 1000;
	const delta = lastAnimate > 0 ? Math.min( now - lastAnimate, 0.1 ) : 0;
	lastAnimate = now;
	if ( driver && timeline.width > 0 ) {

		const { weights: packed, utterance } = timeline.sample( now );
		let changed = false;
		for ( let i = 0; i < packed.length; i ++ ) {

			if ( Math.abs( packed[ i ] - shown[ i ] ) > REDRAW_EPSILON ) changed = true;

		}

		// Paused, the face holds still while time (and the audio) goes on.
		if ( changed && ! paused ) {

			const weights = packed.subarray( 0, packed.length - POSE_WIDTH );
			driver.apply( weights );
			if ( poseSeen && view.posture ) {

				const n = weights.length;
				if ( eyesSeen && driver instanceof VrmDriver && view.vrm?.lookAt ) driver.useGazeFromPose();
				view.posture.applyPose( packed.subarray( n, n + 4 ), packed.subarray( n + 4, n + 8 ) );

			}

			hud.setWeights( weights );
			shown.set( packed );
			needsRedraw = true;

		}

		shownUtterance = utterance;
		audio.show( agent, utterance, () => faceElapsed( utterance ) ?? 0 );
		audio.follow( utterance, faceElapsed( utterance ) );

	}

	if ( driver instanceof VrmDriver ) {

		// Expressions reach the morph targets, the pose the raw bones, and spring bones swing,
		// in update(); keep updating a moment after the last change so the springs settle.
		if ( needsRedraw ) settleUntil = now + SETTLE_S;
		if ( now < settleUntil ) {

			driver.update( delta );
			needsRedraw = true;

		}

	}

	cost.frames ++;
	if ( view.render( needsRedraw ) ) {

		needsRedraw = false;
		cost.drawn ++;
		if ( modelReady && ! firstDrawn ) {

			// Marks for benchmarks: download, parse and set-up, first frame (shader compile).
			firstDrawn = true;
			performance.mark( 'emomorph:first-frame' );

		}

	}

	cost.ms += performance.now() - started;

}

/**
 * Creates the 3-D view and starts the animation loop. Deferred until the model has downloaded:
 * on a machine without a GPU, the renderer's shader compilation would otherwise slow the download
 * of a large model to the point where the server gives up on it.
 */
function createView() {

	if ( view ) return;
	view = new FaceView( document.getElementById( 'stage' ) );
	view.whole = params.get( 'frame' ) === 'body';
	view.renderer.setAnimationLoop( animate );

}

/**
 * Shows a model: parses it, picks the driver (VRM expressions or morph targets), says on the
 * page when it cannot move, guesses the profile when the URL gave none.
 *
 * @param {ArrayBuffer} data
 * @param {string} name the URL or file name (for messages and relative URIs).
 */
async function install( data, name ) {

	const model = await view.show( data, name );
	driver = view.vrm ? new VrmDriver( view.vrm ) : new MorphDriver( model );
	modelReady = true;
	needsRedraw = true;
	hud.showMessage( null );
	if ( driver.targetNames.length === 0 ) {

		const what = view.vrm ? 'expressions' : 'morph targets';
		hud.showMessage( `The model ${ name } has no ${ what }, so the face cannot move.`, 'no-targets' );

	}

	if ( ! params.get( 'profile' ) ) profile = view.vrm ? 'vrm' : MorphDriver.guessProfile( driver.targetNames );

}

/** A `?pose=` still: no stream. The driver's name matching still applies. */
function showStill() {

	const pose = parsePose( params.get( 'pose' ) );
	if ( driver ) {

		driver.neutral();
		const { bound } = driver.bind( pose.names );
		driver.apply( pose.weights );
		hud.setRig( { profile: 'pose', targets: pose.names }, bound );
		hud.setWeights( pose.weights );

	}

	hud.setState( 'pose' );
	posed = true;
	needsRedraw = true;

}

/**
 * Opens a model file from this computer (dropped or chosen): read in the page, nothing
 * uploaded. A file that cannot load gets a message naming it and why; the shown model stays.
 *
 * @param {File} file
 */
async function openFile( file ) {

	if ( ! ModelLoader.accepts( file.name ) ) {

		hud.showMessage( `Cannot load "${ file.name }": not a .glb, .gltf or .vrm file.`, 'load-error' );
		return;

	}

	hud.setState( 'loading' );
	try {

		createView();
		await install( await file.arrayBuffer(), file.name );
		modelUrl = file.name;

	} catch ( error ) {

		hud.showMessage( `Cannot load "${ file.name }": ${ error.message ?? error }`, 'load-error' );
		hud.setState( stream?.state ?? ( posed ? 'pose' : 'loading' ) );
		return;

	}

	if ( posed ) showStill();
	else if ( stream ) watch( agent ); // a new hello with the new model's names
	else hud.setState( 'loading' );

}

/** Drop a file anywhere on the page. */
function listenForDrops() {

	const stage = document.body;
	stage.addEventListener( 'dragover', ( event ) => {

		if ( ! event.dataTransfer?.types.includes( 'Files' ) ) return;
		event.preventDefault();
		event.dataTransfer.dropEffect = 'copy';
		stage.classList.add( 'dropping' );

	} );
	stage.addEventListener( 'dragleave', ( event ) => {

		if ( event.relatedTarget === null ) stage.classList.remove( 'dropping' );

	} );
	stage.addEventListener( 'drop', ( event ) => {

		event.preventDefault();
		stage.classList.remove( 'dropping' );
		const file = event.dataTransfer?.files?.[ 0 ];
		if ( file ) openFile( file );

	} );

}

async function start() {

	hud.setState( 'loading' );
	try {

		const data = await modelData;
		performance.mark( 'emomorph:model-fetched' );
		createView();
		await install( data, modelUrl );
		performance.mark( 'emomorph:model-shown' );

	} catch ( error ) {

		createView();
		hud.showMessage( `Could not load the model ${ modelUrl }: ${ error.message ?? error }`, 'load-error' );
		console.error( error );

	}

	if ( params.has( 'pose' ) ) {

		showStill();
		return;

	}

	const agents = await fetchAgents();
	if ( ! agent ) agent = agents[ 0 ] ?? DEFAULT_AGENT;
	hud.setAgents( agents, agent );
	setInterval( async () => hud.setAgents( await fetchAgents(), agent ), AGENT_POLL_MS );
	watch( agent );

}

hud.addEventListener( 'agent', ( event ) => watch( event.detail ) );
hud.addEventListener( 'file', ( event ) => openFile( event.detail ) );
listenForDrops();
hud.addEventListener( 'audio', async ( event ) => {

	if ( event.detail ) {

		try {

			await audio.enable();

		} catch ( error ) {

			hud.setAudio( false );
			hud.showMessage( `Audio is not available: ${ error.message }`, 'audio' );

		}

	} else {

		audio.disable();

	}

} );
if ( params.get( 'audio' ) === '1' ) {

	hud.setAudio( true );
	// Without a gesture the context may stay suspended; the first click resumes it.
	audio.enable().catch( () => {} );
	window.addEventListener( 'pointerdown', () => audio.enable().catch( () => {} ), { once: true } );

}

window.addEventListener( 'resize', () => {

	needsRedraw = true;

} );

/**
 * The model's base-colour textures as loaded (`compressed` for KTX2 transcoded to a GPU
 * format), for the test hook.
 *
 * @returns {Array<{compressed: boolean, width: number, height: number}>}
 */
function baseColorMaps() {

	const maps = [];
	view?.model?.traverse( ( object ) => {

		for ( const material of [ object.material ].flat() ) {

			const map = material?.map;
			if ( map?.image ) maps.push( { compressed: Boolean( map.isCompressedTexture ), width: map.image.width, height: map.image.height } );

		}

	} );
	return maps;

}

/**
 * Test and debugging hook: read-only views of the page's state.
 */
window.emomorph = {
	/** @returns {string} `loading`, `connecting`, `open`, `live`, `reconnecting`, `closed`. */
	get state() {

		return posed ? 'pose' : stream?.state ?? 'loading';

	},
	/** @returns {object|null} the rig message in force. */
	get rig() {

		return stream?.rig ?? null;

	},
	get agent() {

		return agent;

	},
	get profile() {

		return profile;

	},
	get modelUrl() {

		return modelUrl;

	},
	/** @returns {boolean} the model loaded. */
	get ready() {

		return modelReady;

	},
	/** @returns {boolean} the page has drawn since the last change (safe to take a screenshot). */
	get drawn() {

		return modelReady && ! needsRedraw;

	},
	/** @returns {string[]} the model's morph-target names. */
	get targets() {

		return driver ? [ ...driver.targetNames ] : [];

	},
	/** @returns {string[]} rig targets that drive the model. */
	get bound() {

		return driver ? [ ...driver.bound ] : [];

	},
	/** @returns {object|null} the last sentence message. */
	get lastSentence() {

		return lastSentence;

	},
	/** @returns {string|null} the on-page message, if one is shown. */
	get message() {

		const box = document.querySelector( '#hud .message' );
		return box.hidden ? null : box.textContent;

	},
	/**
	 * @returns {Object<string, number>} the model's morph-target influences by name, now; for a
	 *   VRM, its expression weights by expression name.
	 */
	influences() {

		return driver ? driver.influences() : {};

	},
	/** @returns {Object<string, number>} morph-target influences by name (VRM: after its rules). */
	morphs() {

		if ( ! driver ) return {};
		return driver instanceof VrmDriver ? driver.morphInfluences() : driver.influences();

	},
	/**
	 * @returns {object} what the page made of the model: `vrm` (`null`, `'0'` or `'1'`),
	 *   `relaxed` (arms lowered from a T-pose), `head` (head bone name), `springs` (spring-bone
	 *   joints), `toon` (MToon lighting), `maps` (base-colour textures: size, GPU-compressed).
	 */
	model() {

		const vrm = view?.vrm ?? null;
		return {
			vrm: vrm ? String( vrm.meta?.metaVersion ?? '' ) : null,
			relaxed: view?.posture?.relaxed ?? false,
			head: view?.posture?.headBone?.name ?? null,
			// A head without bones turns as a whole: its root's rotation.
			turnsWhole: Boolean( view?.posture?.pivot ),
			rootQuaternion: view?.model?.quaternion.toArray() ?? null,
			springs: vrm?.springBoneManager?.joints?.size ?? 0,
			toon: view?.toon ?? false,
			maps: baseColorMaps(),
		};

	},
	/**
	 * World positions of humanoid bones (tests: arms down, head pose).
	 *
	 * @param {string} role a VRM humanoid bone name (`head`, `leftUpperArm`, …).
	 * @returns {{position: number[], quaternion: number[]}|null}
	 */
	bone( role ) {

		const posture = view?.posture;
		const bone = posture?.vrm?.humanoid?.getRawBoneNode( role ) ?? posture?.bones[ role ] ?? null;
		if ( ! bone ) return null;
		bone.updateWorldMatrix( true, false );
		const position = bone.getWorldPosition( bone.position.clone() );
		const quaternion = bone.getWorldQuaternion( bone.quaternion.clone() );
		return { position: position.toArray(), quaternion: quaternion.toArray() };

	},
	/**
	 * Where sound and face are in the utterance shown now, read at one instant.
	 *
	 * @returns {{utterance: string|null, audio: number|null, face: number|null}} seconds
	 */
	sync() {

		return { utterance: shownUtterance, audio: audio.position(), face: faceElapsed( shownUtterance ) };

	},
	/** @returns {object} counters: frames, drops, connections, audio. */
	stats() {

		return {
			framesReceived,
			lastSeq: stream?.lastSeq ?? - 1,
			connections: stream?.connections ?? 0,
			droppedStale: ( stream?.dropped.stale ?? 0 ) + timeline.droppedStale,
			droppedMalformed: ( stream?.dropped.malformed ?? 0 ) + timeline.droppedMalformed,
			droppedOverflow: timeline.droppedOverflow,
			audioStarted: audio.started,
			audioOffset: audio.lastOffset,
			audioError: audio.lastError,
			audioResyncs: audio.resyncs,
			animationFrames: cost.frames,
			drawnFrames: cost.drawn,
			animationMs: cost.ms,
		};

	},
	/** Selects another agent, as the selector does. @param {string} id */
	watch,
	/**
	 * Holds the face as it is now (or lets it move again), e.g. to inspect or capture an
	 * expression; the stream stays connected.
	 *
	 * @param {boolean} [on=true]
	 */
	pause( on = true ) {

		paused = on;
		needsRedraw = true;

	},
};

start();
