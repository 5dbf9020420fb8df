/**
 * Plays an utterance's audio in step with the face.
 *
 * The bridge keeps recent utterances' audio at `GET /audio/{agent}/{utterance}.wav`. When the
 * displayed frames move to a new utterance, this fetches its WAV and starts it at the point the
 * face has reached: `played = playout time - time of the utterance's first frame`, so the fetch and
 * decode delay is skipped over rather than added.
 *
 * Browsers start audio only after a user gesture (Chrome's autoplay policy), so `enable()` must be
 * called from a click or key handler. Only one utterance plays at a time; a newer one stops it.
 */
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
		/** @type {number} utterances started (for tests and the HUD). */
		this.started = 0;
		/** @type {number|null} seconds into the last started clip at which it began (the time the
		 * fetch and decode took, skipped so that sound and face stay together). */
		this.lastOffset = null;
		/** @type {string|null} why the last utterance could not play. */
		this.lastError = null;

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
		const query = this.token ? `?token=${ encodeURIComponent( this.token ) }` : '';
		const url = `${ this.base }/audio/${ encodeURIComponent( agent ) }/${ encodeURIComponent( utterance ) }.wav${ query }`;
		this.play( url, controller, elapsed ).catch( ( error ) => {

			if ( error.name !== 'AbortError' ) this.lastError = `${ url }: ${ error.message }`;

		} );

	}

	/**
	 * @private
	 * @param {string} url
	 * @param {AbortController} controller
	 * @param {() => number} elapsed
	 */
	async play( url, controller, elapsed ) {

		const response = await fetch( url, { signal: controller.signal } );
		if ( ! response.ok ) throw new Error( `HTTP ${ response.status }` );
		const buffer = await this.context.decodeAudioData( await response.arrayBuffer() );
		if ( controller.signal.aborted ) return;
		const offset = Math.max( 0, elapsed() );
		if ( offset >= buffer.duration ) return;
		const source = this.context.createBufferSource();
		source.buffer = buffer;
		source.connect( this.context.destination );
		source.start( 0, offset );
		this.source = source;
		this.pending = null;
		this.started ++;
		this.lastOffset = offset;
		this.lastError = null;

	}

}
