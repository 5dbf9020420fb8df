/**
 * The emomorph viewer page: loads a glTF face, connects to the bridge's frame stream for one
 * agent, and drives the face's morph targets at the screen's refresh rate.
 *
 * Query parameters (docs/VIEWER.md):
 * - `model`: glTF/GLB URL (default `/models/face.glb`, the bridge's default face).
 * - `agent`: agent id (default: the first active agent from `GET /agents`, else `default`).
 * - `profile`: `emotion`, `arkit` or `vrm` (default: guessed from the model's target names).
 * - `token`: passed on to the WebSocket URL when the bridge asks for one.
 * - `audio=1`: start with audio playback on (the browser may still wait for a click).
 * - `hud=0`: hide the overlay (for embedding).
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
import { MorphDriver } from './MorphDriver.js';
import { MqttFrameStream } from './MqttFrameStream.js';

const DEFAULT_MODEL = '/models/face.glb';
const DEFAULT_AGENT = 'default';
/** How often the agent selector asks the bridge for active agents, milliseconds. */
const AGENT_POLL_MS = 10000;
/** Smallest weight change that is worth a redraw. */
const REDRAW_EPSILON = 1e-4;

const params = new URLSearchParams( location.search );
const modelUrl = params.get( 'model' ) || DEFAULT_MODEL;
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

/** @type {MorphDriver|null} */
let driver = null;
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
		if ( timeline.push( frame.seq, frame.t, frame.utterance ?? null, frame.weights, performance.now() / 1000 ) ) framesReceived ++;

	} );
	stream.addEventListener( 'sentence', ( event ) => {

		lastSentence = event.detail;
		hud.setSentence( event.detail );

	} );
	stream.connect();

}

/**
 * @param {{profile: string, fps: number, targets: string[], unmatched?: string[], missing?: string[]}} rig
 */
function onRig( rig ) {

	timeline.reset( rig.targets.length, rig.fps );
	shown = new Float32Array( rig.targets.length ).fill( - 1 );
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
function animate() {

	const now = performance.now() / 1000;
	if ( driver && timeline.width > 0 ) {

		const { weights, utterance } = timeline.sample( now );
		let changed = false;
		for ( let i = 0; i < weights.length; i ++ ) {

			if ( Math.abs( weights[ i ] - shown[ i ] ) > REDRAW_EPSILON ) changed = true;

		}

		// Paused, the face holds still while time (and the audio) goes on.
		if ( changed && ! paused ) {

			driver.apply( weights );
			hud.setWeights( weights );
			shown.set( weights );
			needsRedraw = true;

		}

		audio.show( agent, utterance, () => {

			const start = timeline.utteranceStarts.get( utterance );
			const t = timeline.playoutTime( performance.now() / 1000 );
			return start === undefined || t === null ? 0 : t - start;

		} );

	}

	if ( view.render( needsRedraw ) ) needsRedraw = false;

}

/**
 * Creates the 3-D view and starts the animation loop. Deferred until the model has downloaded:
 * on a machine without a GPU, the renderer's shader compilation would otherwise slow the download
 * of a large model to the point where the server gives up on it.
 */
function createView() {

	if ( view ) return;
	view = new FaceView( document.getElementById( 'stage' ) );
	view.renderer.setAnimationLoop( animate );

}

async function start() {

	hud.setState( 'loading' );
	try {

		const data = await modelData;
		createView();
		const model = await view.show( data, modelUrl );
		driver = new MorphDriver( model );
		modelReady = true;
		needsRedraw = true;
		if ( driver.targetNames.length === 0 ) {

			hud.showMessage( `The model ${ modelUrl } has no morph targets, so the face cannot move.`, 'no-targets' );

		}

		if ( ! profile ) profile = MorphDriver.guessProfile( driver.targetNames );

	} catch ( error ) {

		createView();
		hud.showMessage( `Could not load the model ${ modelUrl }: ${ error.message ?? error }`, 'load-error' );
		console.error( error );

	}

	if ( params.has( 'pose' ) ) {

		// A still: no stream. The driver's name matching still applies (canonical fallback).
		const pose = parsePose( params.get( 'pose' ) );
		if ( driver ) {

			const { bound } = driver.bind( pose.names );
			driver.apply( pose.weights );
			hud.setRig( { profile: 'pose', targets: pose.names }, bound );
			hud.setWeights( pose.weights );

		}

		hud.setState( 'pose' );
		posed = true;
		needsRedraw = true;
		return;

	}

	const agents = await fetchAgents();
	if ( ! agent ) agent = agents[ 0 ] ?? DEFAULT_AGENT;
	hud.setAgents( agents, agent );
	setInterval( async () => hud.setAgents( await fetchAgents(), agent ), AGENT_POLL_MS );
	watch( agent );

}

hud.addEventListener( 'agent', ( event ) => watch( event.detail ) );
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
	/** @returns {Object<string, number>} the model's morph-target influences by name, now. */
	influences() {

		return driver ? driver.influences() : {};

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
