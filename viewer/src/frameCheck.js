/**
 * What both frame streams ({@link FrameStream} over the bridge's `/ws`, {@link MqttFrameStream}
 * from a broker) check before a frame reaches the page, so the two drop the same frames.
 */

/**
 * A message's JSON text as an object, or `null` when it is not JSON or not an object (the
 * stream counts it as malformed).
 *
 * @param {string} text
 * @returns {object|null}
 */
export function parseMessage( text ) {

	let message;
	try {

		message = JSON.parse( text );

	} catch {

		return null;

	}

	return message !== null && typeof message === 'object' ? message : null;

}

/**
 * Why a frame message is dropped, or `null` to take it.
 *
 * - `malformed`: `seq` is not an integer, `t` not a number, or `weights` not an array;
 * - `otherRig`: no rig yet, the frame names another rig (`sameRig` false), or its weight count
 *   is not the rig's;
 * - `stale`: `seq` is not above the last frame taken.
 *
 * @param {object} message the decoded frame.
 * @param {{targets: string[]}|null} rig the rig in force.
 * @param {number} lastSeq the last frame taken (-1 for none since the rig).
 * @param {boolean} [sameRig=true] whether the frame is of the rig in force.
 * @returns {'malformed'|'otherRig'|'stale'|null}
 */
export function frameVerdict( message, rig, lastSeq, sameRig = true ) {

	if ( ! Number.isInteger( message.seq ) || typeof message.t !== 'number' || ! Array.isArray( message.weights ) ) return 'malformed';
	if ( rig === null || ! sameRig || message.weights.length !== rig.targets.length ) return 'otherRig';
	if ( message.seq <= lastSeq ) return 'stale';
	return null;

}
