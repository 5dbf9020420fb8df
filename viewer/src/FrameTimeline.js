/**
 * A playout buffer for weight frames: frames arrive at the bridge's frame rate (30 fps by default)
 * with a time stamp on the bridge's clock; the screen refreshes at its own rate (60, 120, 144 Hz).
 * `sample(now)` returns the weights at any instant by linear interpolation between the two frames
 * that bracket it, played out a little behind the newest frame so that network jitter does not
 * make the face stutter.
 *
 * Rules this file keeps:
 * - Pure: no DOM, no WebSocket, no clock. Every time is an argument, in seconds.
 * - Frames are accepted in strictly increasing `seq` only; an older or repeated frame is dropped.
 *   A newer frame whose time is not after the previous one (the bridge's clock stepped back)
 *   starts the buffer over.
 * - Bounded: at most `capacity` frames are kept; when full, the oldest is dropped (latest wins).
 *   Frames already played out are released by `sample`, so a drop means the page fell behind
 *   (a hidden tab, a stalled main thread).
 * - The bridge clock is mapped to the local clock by the smallest `arrival - t` among the last
 *   `capacity` frames: the least delayed frame is the best estimate of the clock offset, and a
 *   moving window lets that estimate follow slow drift.
 */
export class FrameTimeline {

	/**
	 * @param {object} [options]
	 * @param {number} [options.capacity=48] most frames kept (1.6 s at 30 fps).
	 * @param {number} [options.delayFrames=2] how many frame intervals playout lags the newest
	 *   frame: one interval to always have a frame on each side, one more as jitter margin.
	 */
	constructor( { capacity = 48, delayFrames = 2 } = {} ) {

		/** @type {number} */
		this.capacity = capacity;
		/** @type {number} */
		this.delayFrames = delayFrames;
		/** @type {number} frame rate of the current rig, frames per second. */
		this.fps = 30;
		/** @type {number} weights per frame (the rig's length). */
		this.width = 0;
		/** @type {number} seq of the last accepted frame, -1 before the first. */
		this.lastSeq = - 1;
		/** @type {number} frames dropped as older than `lastSeq`. */
		this.droppedStale = 0;
		/** @type {number} frames dropped because the buffer was full. */
		this.droppedOverflow = 0;
		/** @type {number} frames dropped because their length did not match the rig. */
		this.droppedMalformed = 0;
		/** @type {Array<{seq: number, t: number, utterance: (string|null), weights: Float32Array}>} */
		this.frames = [];
		/** @type {number[]} `arrival - t` of the last `capacity` frames, seconds (a ring). */
		this.offsets = [];
		/** @type {Map<string, number>} bridge time of the first frame of each recent utterance. */
		this.utteranceStarts = new Map();
		/** @type {Float32Array} */
		this.output = new Float32Array( 0 );

	}

	/**
	 * Forgets every frame; call when a new rig arrives (the weight layout changes and, after a
	 * reconnect, the bridge's `seq` may start again from 0).
	 *
	 * @param {number} width weights per frame.
	 * @param {number} fps frames per second.
	 */
	reset( width, fps ) {

		this.width = width;
		this.fps = fps > 0 ? fps : 30;
		this.lastSeq = - 1;
		this.frames.length = 0;
		this.offsets.length = 0;
		this.utteranceStarts.clear();
		this.output = new Float32Array( width );

	}

	/**
	 * Adds a frame.
	 *
	 * @param {number} seq frame counter from the bridge.
	 * @param {number} t frame time on the bridge's clock, seconds.
	 * @param {string|null} utterance utterance shown in this frame, or null when idle.
	 * @param {ArrayLike<number>} weights one weight per rig target, 0..1.
	 * @param {number} arrival local time the frame arrived, seconds.
	 * @returns {boolean} whether the frame was kept.
	 */
	push( seq, t, utterance, weights, arrival ) {

		if ( weights.length !== this.width ) {

			this.droppedMalformed ++;
			return false;

		}

		if ( seq <= this.lastSeq ) {

			this.droppedStale ++;
			return false;

		}

		this.lastSeq = seq;
		const newest = this.frames[ this.frames.length - 1 ];
		if ( newest !== undefined && t <= newest.t ) {

			// The bridge's clock stepped back: start the timeline over from this frame rather
			// than interpolate across the jump.
			this.frames.length = 0;
			this.offsets.length = 0;

		}

		if ( this.frames.length >= this.capacity ) {

			this.frames.shift();
			this.droppedOverflow ++;

		}

		this.frames.push( { seq, t, utterance, weights: Float32Array.from( weights ) } );
		this.offsets.push( arrival - t );
		if ( this.offsets.length > this.capacity ) this.offsets.shift();
		if ( utterance !== null && ! this.utteranceStarts.has( utterance ) ) {

			this.utteranceStarts.set( utterance, t );
			// Keep the map as bounded as the frames: only recent utterances matter for audio sync.
			if ( this.utteranceStarts.size > 16 ) {

				this.utteranceStarts.delete( this.utteranceStarts.keys().next().value );

			}

		}

		return true;

	}

	/**
	 * The bridge time shown at local time `now`.
	 *
	 * @param {number} now local time, seconds.
	 * @returns {number|null} bridge seconds, or null before the first frame.
	 */
	playoutTime( now ) {

		if ( this.frames.length === 0 ) return null;
		let offset = Infinity;
		for ( const value of this.offsets ) offset = Math.min( offset, value );
		return now - offset - this.delayFrames / this.fps;

	}

	/**
	 * Weights at local time `now`, interpolated between the frames around the playout time.
	 * Before the first buffered frame it holds the first; past the newest it holds the newest.
	 *
	 * @param {number} now local time, seconds.
	 * @returns {{weights: Float32Array, utterance: (string|null), t: (number|null)}} `weights` is
	 *   reused between calls; copy it to keep it.
	 */
	sample( now ) {

		const frames = this.frames;
		const out = this.output;
		const t = this.playoutTime( now );
		if ( t === null ) return { weights: out, utterance: null, t: null };
		// Release frames played out: keep the one at or before t as the start of the interval.
		while ( frames.length > 2 && frames[ 1 ].t <= t ) frames.shift();

		let i = frames.length - 1;
		while ( i > 0 && frames[ i ].t > t ) i --;
		const a = frames[ i ];
		const b = i + 1 < frames.length ? frames[ i + 1 ] : a;
		const span = b.t - a.t;
		const u = span > 0 ? Math.min( Math.max( ( t - a.t ) / span, 0 ), 1 ) : 0;
		for ( let k = 0; k < out.length; k ++ ) out[ k ] = a.weights[ k ] + ( b.weights[ k ] - a.weights[ k ] ) * u;
		return { weights: out, utterance: a.utterance, t };

	}

}
