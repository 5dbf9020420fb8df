/**
 * Plays an utterance's audio in step with the face.
 *
 * The bridge keeps recent utterances' audio at `GET /audio/{agent}/{utterance}.wav`. When the
 * displayed frames move to a new utterance, this fetches its WAV and starts it at the point the
 * face has reached: `played = playout time - time of the utterance's first frame`, so the fetch and
 * decode delay is skipped over rather than added.
 *
 * The bridge announces an utterance (its sentence messages) before the face shows it, so
 * `prepare()` fetches and decodes the clip then; fetching and decoding take from tenths of a
 * second to seconds on a slow machine, and started only when the face shows it they would cut
 * that much from the clip's start.
 *
 * While a clip plays the face's playout clock stays the master: it is what the jitter buffer
 * moves when frames start coming later (a starved bridge, a busy page), and the sound follows it
 * (`follow()`, the rule in `driftCorrection`), so lips and sound stay together either way.
 *
 * Browsers start audio only after a user gesture (Chrome's autoplay policy), so `enable()` must be
 * called from a click or key handler. Only one utterance plays at a time; a newer one stops it.
 */

/** Clips fetched ahead and kept decoded (the oldest is dropped, its fetch aborted). */
const PREPARED_MAX = 4;

/** Sound and face closer than this (seconds) are left alone. */
export const DRIFT_DEADBAND_S = 0.02;
/** A drift this large (seconds) is cut at once by restarting the clip where the face is: sound
 * trailing the picture by about 125 ms is where viewers notice it (ITU-R BT.1359). */
export const DRIFT_SEEK_S = 0.125;
/** Below that, the playback rate moves by at most this fraction, `DRIFT_GAIN` per second of
 * drift: a 50 ms drift closes in about a second and the voice's pitch moves under a semitone. */
export const DRIFT_MAX_RATE = 0.05;
const DRIFT_GAIN = 1.0;

/**
 * How to bring the sound back to the face: restart it at the face's position (`seek`), or play
 * at `rate` until they meet.
 *
 * @param {number} drift audio position minus face position, seconds (positive: sound ahead).
 * @returns {{seek: boolean, rate: number}}
 */
export function driftCorrection( drift ) {

	if ( ! Number.isFinite( drift ) ) return { seek: false, rate: 1 };
	if ( Math.abs( drift ) >= DRIFT_SEEK_S ) return { seek: true, rate: 1 };
	if ( Math.abs( drift ) <= DRIFT_DEADBAND_S ) return { seek: false, rate: 1 };
	const change = Math.min( Math.max( drift * DRIFT_GAIN, - DRIFT_MAX_RATE ), DRIFT_MAX_RATE );
	return { seek: false, rate: 1 - change };

}
export class AudioSync {

	/**
	 * @param {object} [options]
	 * @param {string} [options.base=''] URL prefix of the bridge (empty: same origin).
	 * @param {string} [options.token=''] the bridge's token, when it asks for one.
	 */
	constructor( { base = '', token = '' } = {} ) {

		this.base = base;
		this.token = token;
		/** @type {AudioContext|null} */
		this.context = null;
		this.enabled = false;
		/** @type {string|null} */
		this.current = null;
		/** @type {AudioBufferSourceNode|null} */
		this.source = null;
		/** @type {AbortController|null} */
		this.pending = null;
		/** @type {Map<string, {controller: AbortController, buffer: Promise<AudioBuffer>}>} clips
		 * fetched ahead, by agent and utterance. */
		this.prepared = new Map();
		/** @type {number} utterances started (for tests and the HUD). */
		this.started = 0;
		/** @type {number|null} seconds into the last started clip at which it began (the time the
		 * fetch and decode took, skipped so that sound and face stay together). */
		this.lastOffset = null;
		/** @type {string|null} why the last utterance could not play. */
		this.lastError = null;
		/** @type {number} audio-clock time of the last change of position or rate. */
		this.anchorTime = 0;
		/** @type {number} seconds into the clip at `anchorTime`. */
		this.anchorPosition = 0;
		/** @type {number} playback rate since `anchorTime`. */
		this.rate = 1;
		/** @type {AudioBuffer|null} the playing clip. */
		this.buffer = null;
		/** @type {number} times the sound was restarted where the face was (drift over
		 * `DRIFT_SEEK_S`), for tests and the HUD. */
		this.resyncs = 0;

	}

	/**
	 * Turns playback on; call from a user gesture.
	 *
	 * @returns {Promise<void>}
	 */
	async enable() {

		this.context ??= new AudioContext();
		await this.context.resume();
		this.enabled = true;

	}

	/** Turns playback off and stops what is playing. */
	disable() {

		this.enabled = false;
		this.stop();
		this.current = null;
		for ( const { controller } of this.prepared.values() ) controller.abort();
		this.prepared.clear();

	}

	/**
	 * Fetches and decodes an utterance's clip ahead of the face showing it; call when the bridge
	 * announces it (a sentence message). Idempotent.
	 *
	 * @param {string} agent
	 * @param {string} utterance
	 */
	prepare( agent, utterance ) {

		if ( this.enabled ) this.clip( agent, utterance );

	}

	/**
	 * @private
	 * @param {string} agent
	 * @param {string} utterance
	 * @returns {{controller: AbortController, buffer: Promise<AudioBuffer>}}
	 */
	clip( agent, utterance ) {

		const key = `${ agent }\n${ utterance }`;
		let entry = this.prepared.get( key );
		if ( entry ) return entry;
		const controller = new AbortController();
		const query = this.token ? `?token=${ encodeURIComponent( this.token ) }` : '';
		const url = `${ this.base }/audio/${ encodeURIComponent( agent ) }/${ encodeURIComponent( utterance ) }.wav${ query }`;
		const buffer = ( async () => {

			const response = await fetch( url, { signal: controller.signal } );
			if ( ! response.ok ) throw new Error( `${ url }: HTTP ${ response.status }` );
			const bytes = await response.arrayBuffer();
			return pcmWav( this.context, bytes ) ?? this.context.decodeAudioData( bytes );

		} )();
		buffer.catch( () => {} ); // reported by play(), if it is ever shown
		entry = { controller, buffer };
		this.prepared.set( key, entry );
		while ( this.prepared.size > PREPARED_MAX ) {

			const [ oldest, { controller: dropped } ] = this.prepared.entries().next().value;
			dropped.abort();
			this.prepared.delete( oldest );

		}

		return entry;

	}

	/** @private */
	stop() {

		this.pending?.abort();
		this.pending = null;
		if ( this.source ) {

			this.source.onended = null;
			this.source.stop();

		}

		this.source = null;

	}

	/**
	 * Seconds into the clip that plays now, by the audio clock; null when none plays.
	 *
	 * @returns {number|null}
	 */
	position() {

		if ( ! this.source || ! this.context ) return null;
		return this.anchorPosition + ( this.context.currentTime - this.anchorTime ) * this.rate;

	}

	/**
	 * Keeps the playing clip with the face; call on every displayed frame.
	 *
	 * @param {string|null} utterance shown now.
	 * @param {number|null} faceElapsed seconds the face is into it (null: not known).
	 */
	follow( utterance, faceElapsed ) {

		const audio = this.position();
		if ( audio === null || utterance !== this.current || faceElapsed === null ) return;
		const { seek, rate } = driftCorrection( audio - faceElapsed );
		if ( seek ) {

			this.resyncs ++;
			this.startAt( Math.max( 0, faceElapsed ) );

		} else if ( rate !== this.rate ) {

			this.anchorPosition = audio;
			this.anchorTime = this.context.currentTime;
			this.rate = rate;
			this.source.playbackRate.value = rate;

		}

	}

	/**
	 * Tells the player which utterance the face shows now; call on every displayed frame.
	 *
	 * @param {string} agent
	 * @param {string|null} utterance shown now, or null when idle.
	 * @param {() => number} elapsed seconds the face is into that utterance, read when audio is ready.
	 */
	show( agent, utterance, elapsed ) {

		if ( ! this.enabled || utterance === this.current ) return;
		this.current = utterance;
		if ( utterance === null ) return; // Let the last one play out; the face may idle before it ends.
		this.stop();
		const controller = new AbortController();
		this.pending = controller;
		this.play( this.clip( agent, utterance ).buffer, controller, elapsed ).catch( ( error ) => {

			if ( error.name !== 'AbortError' ) this.lastError = error.message;

		} );

	}

	/**
	 * @private
	 * @param {Promise<AudioBuffer>} clip
	 * @param {AbortController} controller aborted when another utterance is shown meanwhile
	 * @param {() => number} elapsed
	 */
	async play( clip, controller, elapsed ) {

		const buffer = await clip;
		if ( controller.signal.aborted ) return;
		const offset = Math.max( 0, elapsed() );
		if ( offset >= buffer.duration ) return;
		this.buffer = buffer;
		this.startAt( offset );
		this.pending = null;
		this.started ++;
		this.lastOffset = offset;
		this.lastError = null;

	}

	/**
	 * (Re)starts the current clip `offset` seconds in, at rate 1.
	 *
	 * @private
	 * @param {number} offset
	 */
	startAt( offset ) {

		if ( this.source ) {

			this.source.onended = null;
			this.source.stop();
			this.source = null;

		}

		if ( ! this.buffer || offset >= this.buffer.duration ) return;
		const source = this.context.createBufferSource();
		source.buffer = this.buffer;
		source.connect( this.context.destination );
		source.start( 0, offset );
		this.source = source;
		this.anchorTime = this.context.currentTime;
		this.anchorPosition = offset;
		this.rate = 1;
		source.onended = () => {

			if ( this.source === source ) this.source = null;

		};

	}

}

/** Sample decoders of the WAV formats read directly, by format code and bits per sample. */
const PCM_READERS = {
	'1/8': ( view, at ) => ( view.getUint8( at ) - 128 ) / 128,
	'1/16': ( view, at ) => view.getInt16( at, true ) / 32768,
	'1/24': ( view, at ) => ( ( view.getInt8( at + 2 ) << 16 ) | view.getUint16( at, true ) ) / 8388608,
	'1/32': ( view, at ) => view.getInt32( at, true ) / 2147483648,
	'3/32': ( view, at ) => view.getFloat32( at, true ),
};

/**
 * An AudioBuffer straight from a PCM or float WAV, or null for any other file.
 *
 * decodeAudioData would do the same, but it answers on the page's main thread, which a software
 * WebGL renderer can keep busy for seconds; reading the samples takes milliseconds.
 *
 * @param {BaseAudioContext} context
 * @param {ArrayBuffer} bytes
 * @returns {AudioBuffer|null}
 */
export function pcmWav( context, bytes ) {

	const view = new DataView( bytes );
	const tag = ( at ) => String.fromCharCode( ...new Uint8Array( bytes, at, 4 ) );
	if ( bytes.byteLength < 12 || tag( 0 ) !== 'RIFF' || tag( 8 ) !== 'WAVE' ) return null;
	let format = null;
	for ( let at = 12; at + 8 <= bytes.byteLength; ) {

		const id = tag( at );
		const size = view.getUint32( at + 4, true );
		const body = at + 8;
		if ( id === 'fmt ' && size >= 16 ) {

			let code = view.getUint16( body, true );
			if ( code === 0xfffe && size >= 40 ) code = view.getUint16( body + 24, true ); // extensible
			format = {
				code,
				channels: view.getUint16( body + 2, true ),
				rate: view.getUint32( body + 4, true ),
				bits: view.getUint16( body + 14, true ),
			};

		} else if ( id === 'data' && format ) {

			const read = PCM_READERS[ `${ format.code }/${ format.bits }` ];
			if ( ! read || format.channels < 1 || format.rate < 3000 || format.rate > 768000 ) return null;
			const step = format.bits / 8;
			const frame = step * format.channels;
			const frames = Math.floor( Math.min( size, bytes.byteLength - body ) / frame );
			if ( frames < 1 ) return null;
			const buffer = context.createBuffer( format.channels, frames, format.rate );
			for ( let c = 0; c < format.channels; c ++ ) {

				const samples = new Float32Array( frames );
				for ( let i = 0, at = body + c * step; i < frames; i ++, at += frame ) samples[ i ] = read( view, at );
				buffer.copyToChannel( samples, c );

			}

			return buffer;

		}

		at = body + size + ( size & 1 );

	}

	return null;

}
