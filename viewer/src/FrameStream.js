/**
 * WebSocket client for the bridge's frame stream (`ws://HOST:PORT/ws/{agent}?profile=…`).
 *
 * Protocol (docs/DESIGN.md, schemas/ws.py): the server sends `rig` first, then `frame` at the frame
 * rate and `sentence` as magnitudes arrive. On open this client sends
 * `{"type":"hello","targets":[…]}` with the mesh's target names; the server answers with a rig
 * for exactly those names.
 *
 * Events (`CustomEvent`, payload in `detail`):
 * - `state`: `{state, attempt, retryIn}`; state is one of `connecting`, `open` (socket up, waiting
 *   for a rig), `live` (rig received), `reconnecting`, `closed` (by `close()`).
 * - `rig`: the rig message. Frames after it are in its order.
 * - `frame`: a frame whose `seq` is newer than the last one and whose length matches the rig.
 * - `sentence`: a sentence message.
 *
 * Drop policy: a frame with `seq` not above the last accepted one is dropped, as is a frame whose
 * weight count differs from the rig's; the last seq starts over with every rig, because a bridge
 * that restarted counts from 0 again. Malformed or unknown messages are counted and ignored.
 * Reconnects use exponential backoff with jitter (0.5 s doubling to 10 s), reset once frames
 * flow again (not on the rig alone: a server that sends a rig and then refuses the client must not
 * be retried at the shortest delay forever).
 */
import { frameVerdict, parseMessage } from './frameCheck.js';

export class FrameStream extends EventTarget {

	/** Largest message accepted from the server, characters (a rig of 1,024 long names fits). */
	static MAX_MESSAGE_CHARS = 512 * 1024;

	/**
	 * @param {object} options
	 * @param {string} options.url full WebSocket URL.
	 * @param {string[]} [options.targets] the mesh's morph-target names, sent in `hello`.
	 * @param {number} [options.minBackoff=0.5] first retry delay, seconds.
	 * @param {number} [options.maxBackoff=10] longest retry delay, seconds.
	 */
	constructor( { url, targets = [], minBackoff = 0.5, maxBackoff = 10 } ) {

		super();
		/** @type {string} */
		this.url = url;
		/** @type {string[]} */
		this.targets = targets;
		this.minBackoff = minBackoff;
		this.maxBackoff = maxBackoff;
		/** @type {string} */
		this.state = 'closed';
		/** @type {object|null} the current rig message. */
		this.rig = null;
		/** @type {number} */
		this.lastSeq = - 1;
		/** @type {number} reconnect attempts since the last rig. */
		this.attempt = 0;
		/** @type {number} connections that reached `live`. */
		this.connections = 0;
		/** @type {{stale: number, malformed: number}} */
		this.dropped = { stale: 0, malformed: 0 };
		/** @type {WebSocket|null} */
		this.socket = null;
		/** @type {string|null} code and reason of the last abnormal close by the server. */
		this.closeReason = null;
		/** @type {ReturnType<typeof setTimeout>|null} */
		this.timer = null;
		this.stopped = true;

	}

	/** Opens the connection; it is kept open (reconnecting as needed) until `close()`. */
	connect() {

		this.stopped = false;
		this.open();

	}

	/** Closes the connection and stops reconnecting. */
	close() {

		this.stopped = true;
		if ( this.timer !== null ) clearTimeout( this.timer );
		this.timer = null;
		if ( this.socket ) this.socket.close( 1000 );
		this.socket = null;
		this.setState( 'closed' );

	}

	/** @private */
	open() {

		this.timer = null;
		this.setState( 'connecting' );
		const socket = new WebSocket( this.url );
		this.socket = socket;
		socket.addEventListener( 'open', () => {

			if ( socket !== this.socket ) return;
			this.setState( 'open' );
			if ( this.targets.length > 0 ) socket.send( JSON.stringify( { type: 'hello', version: 1, targets: this.targets } ) );

		} );
		socket.addEventListener( 'message', ( event ) => {

			if ( socket === this.socket ) this.receive( event.data );

		} );
		socket.addEventListener( 'close', ( event ) => {

			if ( socket !== this.socket || this.stopped ) return;
			this.socket = null;
			// 1000/1001: normal close or server going away; 1006: no close frame (process gone).
			// Anything else is the server refusing this client, worth showing.
			this.closeReason = [ 1000, 1001, 1005, 1006 ].includes( event.code ) ? null : `${ event.code } ${ event.reason }`.trim();
			this.scheduleReconnect();

		} );
		// An `error` event is always followed by `close`; the browser already logs the reason.

	}

	/** @private */
	scheduleReconnect() {

		const base = Math.min( this.maxBackoff, this.minBackoff * 2 ** this.attempt );
		const delay = base * ( 0.75 + 0.5 * Math.random() );
		this.attempt ++;
		this.setState( 'reconnecting', delay );
		this.timer = setTimeout( () => this.open(), delay * 1000 );

	}

	/**
	 * @private
	 * @param {string} state
	 * @param {number} [retryIn] seconds until the next attempt.
	 */
	setState( state, retryIn = 0 ) {

		this.state = state;
		this.dispatchEvent( new CustomEvent( 'state', { detail: { state, attempt: this.attempt, retryIn, closeReason: this.closeReason } } ) );

	}

	/**
	 * Handles one message from the server.
	 *
	 * @private
	 * @param {unknown} data
	 */
	receive( data ) {

		if ( typeof data !== 'string' || data.length > FrameStream.MAX_MESSAGE_CHARS ) {

			this.dropped.malformed ++;
			return;

		}

		const message = parseMessage( data );
		if ( message === null ) {

			this.dropped.malformed ++;
			return;

		}

		switch ( message.type ) {

			case 'rig':
				if ( ! Array.isArray( message.targets ) || ! message.targets.every( ( n ) => typeof n === 'string' ) ) {

					this.dropped.malformed ++;
					return;

				}

				this.rig = message;
				this.lastSeq = - 1;
				if ( this.state !== 'live' ) this.connections ++;
				this.setState( 'live' );
				this.dispatchEvent( new CustomEvent( 'rig', { detail: message } ) );
				return;

			case 'frame': {

				const verdict = frameVerdict( message, this.rig, this.lastSeq );
				if ( verdict !== null ) {

					// One rig per connection: a frame that does not fit it is malformed here.
					this.dropped[ verdict === 'stale' ? 'stale' : 'malformed' ] ++;
					return;

				}

				this.lastSeq = message.seq;
				// Frames flow: this connection works, so the next outage starts the backoff over.
				this.attempt = 0;
				this.closeReason = null;
				this.dispatchEvent( new CustomEvent( 'frame', { detail: message } ) );
				return;

			}

			case 'sentence':
				if ( message.magnitudes === null || typeof message.magnitudes !== 'object' ) {

					this.dropped.malformed ++;
					return;

				}

				this.dispatchEvent( new CustomEvent( 'sentence', { detail: message } ) );
				return;

			default:
				// A newer bridge may send message types this viewer does not know: ignore them.
				this.dropped.malformed ++;

		}

	}

}
